//! The transformer's batch-1 path ([`FastPredictor`]): its weights copied into the
//! kernels' buffers, the cross-attention folded once per call into the encoder output,
//! and a key/value cache so that each decoder step is one pass over the decoder's weights.

use super::kernels::{
    Dense, KeyValues, Norm, Transposed, add, attend, axpy, dot, relu, softmax, transpose,
};
use crate::LearnError;
use crate::model::{Transformer, TransformerConfig, positional_encoding};

/// Folds a decoder layer's cross-attention projections into the encoder output's keys
/// and values `kv` (k × 2d: keys | values per token), so that each decoder step costs
/// two products with heads·k rows instead of two with d.
///
/// With q = W_q x + b_q, the score of head h on token j is
/// (q_h · K_{j,h}) / √dh = Σ_i x_i A[i, hj] + β[hj], with
/// A[i, hj] = Σ_{c∈h} W_q[c, i] K[j, c] / √dh and β[hj] = Σ_{c∈h} b_q[c] K[j, c] / √dh.
/// With the weights w_{hj} (softmax over j per head), the output is
/// W_o ctx + b_o = Σ_{hj} w_{hj} B[hj, ·] + b_o, with B[hj, r] = Σ_{c∈h} W_o[r, c] V[j, c].
/// Writes A (`scores`, d → heads·k), β (`score_b`) and B (`out`, heads·k → d), with
/// hj = h·k + j; `row` is scratch of length d.
fn fold_cross_attention(
    layer: &DecoderLayer,
    kv: &[f32],
    heads: usize,
    scores: &mut Transposed,
    score_b: &mut [f32],
    out: &mut Transposed,
    row: &mut [f32],
) {
    let d = row.len();
    let dh = d / heads;
    let k = kv.len() / (2 * d);
    let scale = 1.0 / (dh as f32).sqrt();
    let key = |j: usize, h: usize| &kv[j * 2 * d + h * dh..j * 2 * d + (h + 1) * dh];
    let wq = &layer.cross_q_w;
    for h in 0..heads {
        for j in 0..k {
            // A[·, hj] = Σ_{c∈h} K[j, c] W_q[c, ·] / √dh.
            row.fill(0.0);
            for (c, &kc) in (h * dh..(h + 1) * dh).zip(key(j, h)) {
                axpy(row, kc * scale, &wq[c * d..(c + 1) * d]);
            }
            for (i, &v) in row.iter().enumerate() {
                scores.set(i, h * k + j, v);
            }
        }
    }
    let bq = &layer.cross_q_b;
    for h in 0..heads {
        for j in 0..k {
            score_b[h * k + j] = dot(&bq[h * dh..(h + 1) * dh], key(j, h)) * scale;
        }
    }
    let wo = &layer.cross_o_wt;
    for h in 0..heads {
        for j in 0..k {
            row.fill(0.0);
            for c in h * dh..(h + 1) * dh {
                axpy(row, kv[j * 2 * d + d + c], &wo[c * d..(c + 1) * d]);
            }
            out.set_column(h * k + j, row);
        }
    }
}

#[derive(Debug, Clone)]
struct EncoderLayer {
    /// Query, key and value projections stacked: d → 3d.
    qkv: Dense,
    o: Dense,
    up: Dense,
    down: Dense,
    norm1: Norm,
    norm2: Norm,
}

#[derive(Debug, Clone)]
struct DecoderLayer {
    self_q: Dense,
    /// Key and value projections stacked: d → 2d, written straight into the cache.
    self_kv: Dense,
    self_o: Dense,
    /// Cross-attention query projection, row-major (d × d, folded into the scores in
    /// each call).
    cross_q_w: Vec<f32>,
    cross_q_b: Vec<f32>,
    /// Key and value projections of the encoder output, stacked: d → 2d.
    cross_kv: Dense,
    /// Cross-attention output projection, transposed (d × d, folded into the values in
    /// each call).
    cross_o_wt: Vec<f32>,
    cross_o_b: Vec<f32>,
    up: Dense,
    down: Dense,
    norm1: Norm,
    norm2: Norm,
    norm3: Norm,
}

/// Every buffer `predict` writes to.
#[derive(Debug, Clone)]
struct Scratch {
    /// Encoder activations, k × d.
    enc_x: Vec<f32>,
    /// Encoder queries | keys | values, k × 3d.
    enc_qkv: Vec<f32>,
    /// Encoder attention context, k × d.
    enc_ctx: Vec<f32>,
    /// Encoder sublayer output, k × d.
    enc_tmp: Vec<f32>,
    /// Encoder feed-forward hidden layer, k × ff.
    enc_hidden: Vec<f32>,
    /// The encoder output's keys | values for one decoder layer, k × 2d.
    cross_kv: Vec<f32>,
    /// Per decoder layer, the map from the decoder activation to the cross-attention
    /// scores, d → heads·k, see [`fold_cross_attention`].
    cross_scores: Vec<Transposed>,
    /// Per decoder layer, the scores' constant part, heads·k.
    cross_score_b: Vec<f32>,
    /// Per decoder layer, the map from the attention weights to the output, heads·k → d.
    cross_out: Vec<Transposed>,
    /// Scratch for the fold, d.
    row: Vec<f32>,
    /// Cross-attention weights, heads·k (head-major).
    cross_weights: Vec<f32>,
    /// Per decoder layer, the decoder's keys | values so far, H × 2d.
    self_kv: Vec<f32>,
    /// Decoder activation, d.
    x: Vec<f32>,
    /// Query, d.
    q: Vec<f32>,
    /// Attention context, d.
    ctx: Vec<f32>,
    /// Sublayer output, d.
    tmp: Vec<f32>,
    /// Feed-forward hidden layer, ff.
    hidden: Vec<f32>,
    /// Indices of the hidden layer's nonzero entries, ff.
    nonzero: Vec<usize>,
    /// Attention scores, max(k, H).
    scores: Vec<f32>,
    /// Decoder input token, m.
    token: Vec<f32>,
}

/// A layer's weights and biases, as [`Dense::parts`] reads them.
type Parts = (Vec<f32>, Vec<f32>);

/// The query, key, value and output projections (each d → d) of `a`.
fn attention_parts(
    a: &crate::model::Attention,
    d: usize,
    what: &str,
) -> Result<[Parts; 4], LearnError> {
    Ok([
        Dense::parts(&a.q, d, d, &format!("{what}.q"))?,
        Dense::parts(&a.k, d, d, &format!("{what}.k"))?,
        Dense::parts(&a.v, d, d, &format!("{what}.v"))?,
        Dense::parts(&a.o, d, d, &format!("{what}.o"))?,
    ])
}

impl EncoderLayer {
    /// Copies encoder layer `i` (width `d`, feed-forward width `f`).
    fn new(
        l: &crate::model::EncoderLayer,
        i: usize,
        d: usize,
        f: usize,
    ) -> Result<Self, LearnError> {
        let [q, k, v, o] = attention_parts(&l.attention, d, &format!("encoder.{i}.attention"))?;
        Ok(EncoderLayer {
            qkv: Dense::stack(&[q, k, v], d),
            o: Dense::stack(&[o], d),
            up: Dense::from(&l.feed_forward.up, d, f, &format!("encoder.{i}.up"))?,
            down: Dense::from(&l.feed_forward.down, f, d, &format!("encoder.{i}.down"))?,
            norm1: Norm::from(&l.norm1, d, &format!("encoder.{i}.norm1"))?,
            norm2: Norm::from(&l.norm2, d, &format!("encoder.{i}.norm2"))?,
        })
    }

    /// The layer over the k tokens of `s.enc_x`, in place.
    fn apply(&self, s: &mut Scratch, d: usize, heads: usize, k: usize) {
        self.qkv.apply(&s.enc_x, &mut s.enc_qkv);
        let kv = KeyValues {
            rows: &s.enc_qkv,
            stride: 3 * d,
            key: d,
            value: 2 * d,
            n: k,
        };
        for (i, ctx) in s.enc_ctx.chunks_exact_mut(d).enumerate() {
            let q = &s.enc_qkv[i * 3 * d..i * 3 * d + d];
            attend(q, &kv, heads, &mut s.scores, ctx);
        }
        self.o.apply(&s.enc_ctx, &mut s.enc_tmp);
        add(&mut s.enc_x, &s.enc_tmp);
        self.norm1.apply(&mut s.enc_x);
        self.up.apply(&s.enc_x, &mut s.enc_hidden);
        relu(&mut s.enc_hidden);
        self.down.apply(&s.enc_hidden, &mut s.enc_tmp);
        add(&mut s.enc_x, &s.enc_tmp);
        self.norm2.apply(&mut s.enc_x);
    }
}

impl DecoderLayer {
    /// Copies decoder layer `i` (width `d`, feed-forward width `f`).
    fn new(
        l: &crate::model::DecoderLayer,
        i: usize,
        d: usize,
        f: usize,
    ) -> Result<Self, LearnError> {
        let [sq, sk, sv, so] =
            attention_parts(&l.self_attention, d, &format!("decoder.{i}.self_attention"))?;
        let [cq, ck, cv, co] = attention_parts(
            &l.cross_attention,
            d,
            &format!("decoder.{i}.cross_attention"),
        )?;
        Ok(DecoderLayer {
            self_q: Dense::stack(&[sq], d),
            self_kv: Dense::stack(&[sk, sv], d),
            self_o: Dense::stack(&[so], d),
            cross_q_w: cq.0,
            cross_q_b: cq.1,
            cross_kv: Dense::stack(&[ck, cv], d),
            cross_o_wt: transpose(&co.0, d, d),
            cross_o_b: co.1,
            up: Dense::from(&l.feed_forward.up, d, f, &format!("decoder.{i}.up"))?,
            down: Dense::from(&l.feed_forward.down, f, d, &format!("decoder.{i}.down"))?,
            norm1: Norm::from(&l.norm1, d, &format!("decoder.{i}.norm1"))?,
            norm2: Norm::from(&l.norm2, d, &format!("decoder.{i}.norm2"))?,
            norm3: Norm::from(&l.norm3, d, &format!("decoder.{i}.norm3"))?,
        })
    }
}

impl Scratch {
    /// Every buffer of a model of `c`, zeroed.
    fn new(c: &TransformerConfig) -> Self {
        let (d, f) = (c.d_model, c.feed_forward);
        let (k, h, heads) = (c.history, c.horizon, c.heads);
        let len = k.max(h);
        Scratch {
            enc_x: vec![0.0; k * d],
            enc_qkv: vec![0.0; k * 3 * d],
            enc_ctx: vec![0.0; k * d],
            enc_tmp: vec![0.0; k * d],
            enc_hidden: vec![0.0; k * f],
            cross_kv: vec![0.0; k * 2 * d],
            cross_scores: vec![Transposed::zeros(d, heads * k); c.decoder_layers],
            cross_score_b: vec![0.0; c.decoder_layers * heads * k],
            cross_out: vec![Transposed::zeros(heads * k, d); c.decoder_layers],
            row: vec![0.0; d],
            cross_weights: vec![0.0; heads * k],
            self_kv: vec![0.0; c.decoder_layers * h * 2 * d],
            x: vec![0.0; d],
            q: vec![0.0; d],
            ctx: vec![0.0; d],
            tmp: vec![0.0; d],
            hidden: vec![0.0; f],
            nonzero: vec![0; f],
            scores: vec![0.0; len],
            token: vec![0.0; c.control_dim],
        }
    }
}

/// Weights copied out of a `Transformer` into plain row-major buffers, with every
/// scratch buffer allocated once.
#[derive(Debug, Clone)]
pub struct FastPredictor {
    config: TransformerConfig,
    feature_embedding: Dense,
    control_embedding: Dense,
    encoder: Vec<EncoderLayer>,
    encoder_norm: Norm,
    decoder: Vec<DecoderLayer>,
    decoder_norm: Norm,
    head: Dense,
    /// max(k, H) × d.
    positions: Vec<f32>,
    /// √d, the embeddings' scale.
    embed_scale: f32,
    s: Scratch,
}

impl FastPredictor {
    /// Copies the weights of `model` and allocates the scratch buffers.
    pub fn new(model: &Transformer) -> Result<Self, LearnError> {
        let c = model.config.clone();
        c.validate()?;
        let (d, f) = (c.d_model, c.feed_forward);
        let encoder = model
            .encoder
            .iter()
            .enumerate()
            .map(|(i, l)| EncoderLayer::new(l, i, d, f))
            .collect::<Result<Vec<_>, LearnError>>()?;
        let decoder = model
            .decoder
            .iter()
            .enumerate()
            .map(|(i, l)| DecoderLayer::new(l, i, d, f))
            .collect::<Result<Vec<_>, LearnError>>()?;
        let len = c.history.max(c.horizon);
        let s = Scratch::new(&c);
        Ok(Self {
            feature_embedding: Dense::from(
                &model.feature_embedding,
                c.feature_dim,
                d,
                "feature_embedding",
            )?,
            control_embedding: Dense::from(
                &model.control_embedding,
                c.control_dim,
                d,
                "control_embedding",
            )?,
            encoder,
            encoder_norm: Norm::from(&model.encoder_norm, d, "encoder_norm")?,
            decoder,
            decoder_norm: Norm::from(&model.decoder_norm, d, "decoder_norm")?,
            head: Dense::from(&model.head, d, c.control_dim, "head")?,
            positions: positional_encoding(len, d),
            embed_scale: (d as f64).sqrt() as f32,
            s,
            config: c,
        })
    }

    /// The sizes of the model.
    pub fn config(&self) -> &TransformerConfig {
        &self.config
    }

    /// `src`: k × F normalised features (row-major); writes H × m normalised controls
    /// into `out`. Allocates nothing.
    ///
    /// # Panics
    /// If `src` is not k·F long or `out` not H·m.
    pub fn predict(&mut self, src: &[f32], out: &mut [f32]) {
        let c = &self.config;
        let (k, h, m) = (c.history, c.horizon, c.control_dim);
        assert_eq!(
            src.len(),
            k * c.feature_dim,
            "FastPredictor::predict: `src` must hold k × F = {k} × {} features",
            c.feature_dim
        );
        assert_eq!(
            out.len(),
            h * m,
            "FastPredictor::predict: `out` must hold H × m = {h} × {m} controls"
        );
        self.encode(src);
        self.fold_encoder_output();
        self.decode(out);
    }

    /// The encoder over the k feature vectors of `src`, into `s.enc_x`.
    fn encode(&mut self, src: &[f32]) {
        let c = &self.config;
        let (d, heads, k) = (c.d_model, c.heads, c.history);
        let s = &mut self.s;
        self.feature_embedding.apply(src, &mut s.enc_x);
        for (x, p) in s
            .enc_x
            .chunks_exact_mut(d)
            .zip(self.positions.chunks_exact(d))
        {
            for (v, p) in x.iter_mut().zip(p) {
                *v = *v * self.embed_scale + p;
            }
        }
        for layer in &self.encoder {
            layer.apply(s, d, heads, k);
        }
        self.encoder_norm.apply(&mut s.enc_x);
    }

    /// The encoder output's keys and values, once per decoder layer, folded with the
    /// query and output projections.
    fn fold_encoder_output(&mut self) {
        let c = &self.config;
        let (heads, k) = (c.heads, c.history);
        let s = &mut self.s;
        let hk = heads * k;
        let folds = self
            .decoder
            .iter()
            .zip(&mut s.cross_scores)
            .zip(s.cross_score_b.chunks_exact_mut(hk))
            .zip(&mut s.cross_out);
        for (((layer, scores), score_b), out) in folds {
            layer.cross_kv.apply(&s.enc_x, &mut s.cross_kv);
            fold_cross_attention(layer, &s.cross_kv, heads, scores, score_b, out, &mut s.row);
        }
    }

    /// The decoder, one token at a time from the zero start token, each output fed back
    /// as the next input: the H × m controls into `out`.
    fn decode(&mut self, out: &mut [f32]) {
        let c = &self.config;
        let (d, heads, k, h, m) = (c.d_model, c.heads, c.history, c.horizon, c.control_dim);
        let s = &mut self.s;
        let hk = heads * k;
        s.token.fill(0.0);
        for t in 0..h {
            self.control_embedding.apply(&s.token, &mut s.x);
            for (v, p) in s.x.iter_mut().zip(&self.positions[t * d..(t + 1) * d]) {
                *v = *v * self.embed_scale + p;
            }
            let layers = self
                .decoder
                .iter()
                .zip(s.self_kv.chunks_exact_mut(h * 2 * d))
                .zip(&s.cross_scores)
                .zip(s.cross_score_b.chunks_exact(hk))
                .zip(&s.cross_out);
            for ((((layer, cache), scores), score_b), cross_out) in layers {
                // Causal self-attention over tokens 0..=t.
                layer.self_q.apply(&s.x, &mut s.q);
                layer
                    .self_kv
                    .apply(&s.x, &mut cache[t * 2 * d..(t + 1) * 2 * d]);
                let kv = KeyValues {
                    rows: cache,
                    stride: 2 * d,
                    key: 0,
                    value: d,
                    n: t + 1,
                };
                attend(&s.q, &kv, heads, &mut s.scores, &mut s.ctx);
                layer.self_o.apply(&s.ctx, &mut s.tmp);
                add(&mut s.x, &s.tmp);
                layer.norm1.apply(&mut s.x);
                // Cross-attention over the encoder output.
                scores.apply(score_b, &s.x, &mut s.cross_weights);
                for w in s.cross_weights.chunks_exact_mut(k) {
                    softmax(w);
                }
                cross_out.apply(&layer.cross_o_b, &s.cross_weights, &mut s.tmp);
                add(&mut s.x, &s.tmp);
                layer.norm2.apply(&mut s.x);
                // Feed-forward.
                layer.up.apply(&s.x, &mut s.hidden);
                relu(&mut s.hidden);
                let down = &layer.down;
                down.w
                    .apply_sparse(&down.b, &s.hidden, &mut s.tmp, &mut s.nonzero);
                add(&mut s.x, &s.tmp);
                layer.norm3.apply(&mut s.x);
            }
            self.decoder_norm.apply(&mut s.x);
            let control = &mut out[t * m..(t + 1) * m];
            self.head.apply(&s.x, control);
            s.token.copy_from_slice(control);
        }
    }
}
