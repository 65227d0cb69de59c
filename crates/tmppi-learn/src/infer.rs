//! A lean batch-1 inference path for the [`Transformer`]: the weights copied into plain
//! `f32` buffers, hand-written matrix–vector products, and a key/value cache for the
//! decoder's self-attention, so that each autoregressive step costs one pass over the
//! decoder's weights instead of a recomputation of the whole prefix.
//!
//! [`FastPredictor::predict`] computes what [`Transformer::predict`] computes for one
//! history (evaluation mode): the encoder over the k feature vectors, then H decoder
//! steps from the zero start token, each feeding its output back as the next input.
//! The encoder output's keys and values are computed once per call for every decoder
//! layer; the decoder's own keys and values are appended to the cache step by step.
//! Every buffer is allocated in [`FastPredictor::new`]; `predict` allocates nothing.
//!
//! A step is bound by the memory traffic of the decoder's weights, so the path reads
//! as few of them as it can, exactly (up to rounding):
//! - the matrices are stored transposed, so a product is a sum of scaled contiguous
//!   rows that the loop vectoriser packs along the outputs;
//! - each call folds the cross-attention's query and output projections into the
//!   encoder output's keys and values, so a step reads
//!   2·heads·k·d numbers for the cross-attention instead of 2·d²;
//! - the second feed-forward product skips the rows of hidden units the ReLU zeroed.
//!
//! [`FastMlp`] is the same for the one-pass MLP ([`crate::model::Mlp`]): its layers as
//! transposed matrix–vector products, each after the first skipping the rows of the
//! inputs its ReLU zeroed; [`Predictor`] is either, as the model is.

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use tmppi::VectorUnit;
use tmppi::noise::Stream;
use tmppi::simd::{Dispatch, Kernel};

use crate::LearnError;
use crate::model::{
    LAYER_NORM_EPS, Mlp, Network, Transformer, TransformerConfig, positional_encoding,
};

fn compute(e: candle_core::Error) -> LearnError {
    LearnError::Compute(e.to_string())
}

/// The elements of `t`, after checking it has `len` of them.
fn values(t: &Tensor, len: usize, what: &str) -> Result<Vec<f32>, LearnError> {
    let v = t
        .to_dtype(DType::F32)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(compute)?;
    if v.len() != len {
        return Err(LearnError::Compute(format!(
            "{what}: expected {len} values, found {}",
            v.len()
        )));
    }
    Ok(v)
}

/// Input rows taken together in [`Transposed::apply`].
const BLOCK: usize = 8;

/// The weights of a map `y = W x` (W: `out × inp`) stored transposed: row-major
/// `inp × out`, row i being W's column i. A product is then a sum of scaled contiguous
/// rows, which the loop vectoriser turns into packed multiply–adds along the outputs
/// without reassociating any reduction.
#[derive(Debug, Clone)]
struct Transposed {
    wt: Vec<f32>,
    inp: usize,
    out: usize,
}

impl Transposed {
    fn zeros(inp: usize, out: usize) -> Self {
        Self {
            wt: vec![0.0; inp * out],
            inp,
            out,
        }
    }

    /// From W row-major (`out × inp`).
    fn from_rows(w: &[f32], inp: usize, out: usize) -> Self {
        Self {
            wt: transpose(w, inp, out),
            inp,
            out,
        }
    }

    #[inline]
    fn set(&mut self, i: usize, o: usize, v: f32) {
        self.wt[i * self.out + o] = v;
    }

    /// Sets W[·, i], the weights from input `i` to every output.
    fn set_column(&mut self, i: usize, column: &[f32]) {
        self.wt[i * self.out..(i + 1) * self.out].copy_from_slice(column);
    }

    /// `ys[j] = W xs[j] + b` for the tokens `xs[j]` (rows of `inp`) into `ys` (rows of
    /// `out`). Each block of `BLOCK` rows of Wᵀ is applied to every token while it is in
    /// cache.
    fn apply(&self, b: &[f32], xs: &[f32], ys: &mut [f32]) {
        Dispatch::new(VectorUnit::default()).run(Apply { w: self, b, xs, ys })
    }

    /// [`Transposed::apply`], inlined into code compiled for the vector unit.
    #[inline(always)]
    fn apply_here(&self, b: &[f32], xs: &[f32], ys: &mut [f32]) {
        let (inp, out) = (self.inp, self.out);
        debug_assert_eq!(b.len(), out);
        debug_assert_eq!(xs.len() % inp, 0);
        debug_assert_eq!(ys.len(), xs.len() / inp * out);
        for y in ys.chunks_exact_mut(out) {
            y.copy_from_slice(b);
        }
        let blocks = inp / BLOCK;
        for (i, wb) in self.wt.chunks_exact(BLOCK * out).enumerate() {
            for (x, y) in xs.chunks_exact(inp).zip(ys.chunks_exact_mut(out)) {
                let xb: &[f32; BLOCK] = x[i * BLOCK..(i + 1) * BLOCK]
                    .try_into()
                    .expect("a block of BLOCK inputs");
                axpy_block(y, xb, wb);
            }
        }
        for (i, w) in self.wt.chunks_exact(out).enumerate().skip(blocks * BLOCK) {
            for (x, y) in xs.chunks_exact(inp).zip(ys.chunks_exact_mut(out)) {
                axpy(y, x[i], w);
            }
        }
    }

    /// `y = W x + b` for one token, reading only the rows of Wᵀ whose input is not zero
    /// (after a ReLU, about half of them), so the skipped rows cost no memory traffic.
    /// `nonzero` is scratch of length `inp`.
    fn apply_sparse(&self, b: &[f32], x: &[f32], y: &mut [f32], nonzero: &mut [usize]) {
        Dispatch::new(VectorUnit::default()).run(ApplySparse {
            w: self,
            b,
            x,
            y,
            nonzero,
        })
    }

    /// [`Transposed::apply_sparse`], inlined into code compiled for the vector unit.
    #[inline(always)]
    fn apply_sparse_here(&self, b: &[f32], x: &[f32], y: &mut [f32], nonzero: &mut [usize]) {
        let out = self.out;
        debug_assert_eq!(x.len(), self.inp);
        debug_assert_eq!(y.len(), out);
        let mut n = 0;
        for (i, &v) in x.iter().enumerate() {
            nonzero[n] = i;
            n += usize::from(v != 0.0);
        }
        y.copy_from_slice(b);
        let row = |i: usize| &self.wt[i * out..(i + 1) * out];
        let mut blocks = nonzero[..n].chunks_exact(BLOCK);
        for idx in &mut blocks {
            let idx: &[usize; BLOCK] = idx.try_into().expect("a block of BLOCK indices");
            axpy_rows(y, &idx.map(|i| x[i]), idx.map(row));
        }
        for &i in blocks.remainder() {
            axpy(y, x[i], row(i));
        }
    }
}

/// [`Transposed::apply`] as work for the vector unit.
struct Apply<'a> {
    w: &'a Transposed,
    b: &'a [f32],
    xs: &'a [f32],
    ys: &'a mut [f32],
}

impl Kernel for Apply<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.w.apply_here(self.b, self.xs, self.ys);
    }
}

/// [`Transposed::apply_sparse`] as work for the vector unit.
struct ApplySparse<'a> {
    w: &'a Transposed,
    b: &'a [f32],
    x: &'a [f32],
    y: &'a mut [f32],
    nonzero: &'a mut [usize],
}

impl Kernel for ApplySparse<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.w
            .apply_sparse_here(self.b, self.x, self.y, self.nonzero);
    }
}

/// `y += Σ_r x[r] w_r` for the `BLOCK` consecutive rows `w_r` of `w` (each `y.len()`
/// long).
#[inline(always)]
fn axpy_block(y: &mut [f32], x: &[f32; BLOCK], w: &[f32]) {
    let n = y.len();
    let (w0, w) = w.split_at(n);
    let (w1, w) = w.split_at(n);
    let (w2, w) = w.split_at(n);
    let (w3, w) = w.split_at(n);
    let (w4, w) = w.split_at(n);
    let (w5, w) = w.split_at(n);
    let (w6, w7) = w.split_at(n);
    axpy_rows(y, x, [w0, w1, w2, w3, w4, w5, w6, w7]);
}

/// `y += Σ_r x[r] w[r]` for `BLOCK` rows `w[r]` (each at least `y.len()` long), summed
/// as a balanced tree.
#[inline(always)]
fn axpy_rows(y: &mut [f32], x: &[f32; BLOCK], w: [&[f32]; BLOCK]) {
    let n = y.len();
    let [w0, w1, w2, w3, w4, w5, w6, w7] = w;
    let [x0, x1, x2, x3, x4, x5, x6, x7] = *x;
    let rows = y
        .iter_mut()
        .zip(&w0[..n])
        .zip(&w1[..n])
        .zip(&w2[..n])
        .zip(&w3[..n])
        .zip(&w4[..n])
        .zip(&w5[..n])
        .zip(&w6[..n])
        .zip(&w7[..n]);
    for ((((((((y, a0), a1), a2), a3), a4), a5), a6), a7) in rows {
        *y += ((x0 * a0 + x1 * a1) + (x2 * a2 + x3 * a3))
            + ((x4 * a4 + x5 * a5) + (x6 * a6 + x7 * a7));
    }
}

/// A dense layer `y = W x + b`.
#[derive(Debug, Clone)]
struct Dense {
    w: Transposed,
    b: Vec<f32>,
}

impl Dense {
    /// The weights (row-major `out × inp`) and biases of `l`.
    fn parts(
        l: &candle_nn::Linear,
        inp: usize,
        out: usize,
        what: &str,
    ) -> Result<(Vec<f32>, Vec<f32>), LearnError> {
        let w = values(l.weight(), out * inp, &format!("{what}.weight"))?;
        let b = match l.bias() {
            Some(b) => values(b, out, &format!("{what}.bias"))?,
            None => vec![0.0; out],
        };
        Ok((w, b))
    }

    /// Stacks layers with the same input size into one (their outputs concatenated).
    fn stack(parts: &[(Vec<f32>, Vec<f32>)], inp: usize) -> Self {
        let w: Vec<f32> = parts.iter().flat_map(|p| p.0.iter().copied()).collect();
        let b: Vec<f32> = parts.iter().flat_map(|p| p.1.iter().copied()).collect();
        Self {
            w: Transposed::from_rows(&w, inp, b.len()),
            b,
        }
    }

    fn from(l: &candle_nn::Linear, inp: usize, out: usize, what: &str) -> Result<Self, LearnError> {
        Ok(Self::stack(&[Self::parts(l, inp, out, what)?], inp))
    }

    /// `ys[j] = W xs[j] + b` for the tokens `xs[j]` (rows of `inp`) into `ys` (rows of
    /// `out`).
    fn apply(&self, xs: &[f32], ys: &mut [f32]) {
        self.w.apply(&self.b, xs, ys);
    }
}

/// `y += a · x`.
#[inline(always)]
fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// W (row-major `out × inp`) transposed.
fn transpose(w: &[f32], inp: usize, out: usize) -> Vec<f32> {
    let mut t = vec![0.0; inp * out];
    for (o, row) in w.chunks_exact(inp).enumerate() {
        for (i, &v) in row.iter().enumerate() {
            t[i * out + o] = v;
        }
    }
    t
}

/// `a · b`, with four partial sums.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    let n = a.len() / 4 * 4;
    let mut acc = [0.0f32; 4];
    for (x, y) in a[..n].chunks_exact(4).zip(b[..n].chunks_exact(4)) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f32 = a[n..].iter().zip(&b[n..]).map(|(x, y)| x * y).sum();
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// `x ← x + r`.
fn add(x: &mut [f32], r: &[f32]) {
    for (a, b) in x.iter_mut().zip(r) {
        *a += b;
    }
}

/// A layer norm's affine part.
#[derive(Debug, Clone)]
struct Norm {
    gain: Vec<f32>,
    bias: Vec<f32>,
}

impl Norm {
    fn from(n: &candle_nn::LayerNorm, d: usize, what: &str) -> Result<Self, LearnError> {
        let gain = values(n.weight(), d, &format!("{what}.weight"))?;
        let bias = match n.bias() {
            Some(b) => values(b, d, &format!("{what}.bias"))?,
            None => vec![0.0; d],
        };
        Ok(Self { gain, bias })
    }

    /// Normalises every row of `x` (rows of `d`) in place, with the biased variance.
    fn apply(&self, x: &mut [f32]) {
        let d = self.gain.len();
        let inv_d = 1.0 / d as f32;
        for row in x.chunks_exact_mut(d) {
            let mean = row.iter().sum::<f32>() * inv_d;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() * inv_d;
            let inv_std = 1.0 / (var + LAYER_NORM_EPS as f32).sqrt();
            for ((v, g), b) in row.iter_mut().zip(&self.gain).zip(&self.bias) {
                *v = (*v - mean) * inv_std * g + b;
            }
        }
    }
}

/// Softmax of `s` in place, with the maximum subtracted first.
fn softmax(s: &mut [f32]) {
    let max = s.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for v in s.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    for v in s.iter_mut() {
        *v *= inv;
    }
}

/// Where the keys and values of `n` tokens lie in a buffer of rows.
struct KeyValues<'a> {
    rows: &'a [f32],
    stride: usize,
    key: usize,
    value: usize,
    n: usize,
}

/// Multi-head attention of one query `q` (length d) over `kv`: for each head,
/// softmax(q_h · k_h / √dh) over the tokens, then the weighted sum of the v_h into `ctx`.
fn attend(q: &[f32], kv: &KeyValues, heads: usize, scores: &mut [f32], ctx: &mut [f32]) {
    let d = q.len();
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let scores = &mut scores[..kv.n];
    for h in 0..heads {
        let qh = &q[h * dh..(h + 1) * dh];
        for (j, s) in scores.iter_mut().enumerate() {
            let k = kv.key + j * kv.stride + h * dh;
            *s = dot(qh, &kv.rows[k..k + dh]) * scale;
        }
        softmax(scores);
        let ch = &mut ctx[h * dh..(h + 1) * dh];
        ch.fill(0.0);
        for (j, &w) in scores.iter().enumerate() {
            let v = kv.value + j * kv.stride + h * dh;
            for (c, x) in ch.iter_mut().zip(&kv.rows[v..v + dh]) {
                *c += w * x;
            }
        }
    }
}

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
        let dense = |l: &candle_nn::Linear, inp: usize, out: usize, what: String| {
            Dense::from(l, inp, out, &what)
        };
        type Parts = (Vec<f32>, Vec<f32>);
        let attention =
            |a: &crate::model::Attention, what: &str| -> Result<[Parts; 4], LearnError> {
                Ok([
                    Dense::parts(&a.q, d, d, &format!("{what}.q"))?,
                    Dense::parts(&a.k, d, d, &format!("{what}.k"))?,
                    Dense::parts(&a.v, d, d, &format!("{what}.v"))?,
                    Dense::parts(&a.o, d, d, &format!("{what}.o"))?,
                ])
            };
        let encoder = model
            .encoder
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let [q, k, v, o] = attention(&l.attention, &format!("encoder.{i}.attention"))?;
                Ok(EncoderLayer {
                    qkv: Dense::stack(&[q, k, v], d),
                    o: Dense::stack(&[o], d),
                    up: dense(&l.feed_forward.up, d, f, format!("encoder.{i}.up"))?,
                    down: dense(&l.feed_forward.down, f, d, format!("encoder.{i}.down"))?,
                    norm1: Norm::from(&l.norm1, d, &format!("encoder.{i}.norm1"))?,
                    norm2: Norm::from(&l.norm2, d, &format!("encoder.{i}.norm2"))?,
                })
            })
            .collect::<Result<Vec<_>, LearnError>>()?;
        let decoder = model
            .decoder
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let [sq, sk, sv, so] =
                    attention(&l.self_attention, &format!("decoder.{i}.self_attention"))?;
                let [cq, ck, cv, co] =
                    attention(&l.cross_attention, &format!("decoder.{i}.cross_attention"))?;
                Ok(DecoderLayer {
                    self_q: Dense::stack(&[sq], d),
                    self_kv: Dense::stack(&[sk, sv], d),
                    self_o: Dense::stack(&[so], d),
                    cross_q_w: cq.0,
                    cross_q_b: cq.1,
                    cross_kv: Dense::stack(&[ck, cv], d),
                    cross_o_wt: transpose(&co.0, d, d),
                    cross_o_b: co.1,
                    up: dense(&l.feed_forward.up, d, f, format!("decoder.{i}.up"))?,
                    down: dense(&l.feed_forward.down, f, d, format!("decoder.{i}.down"))?,
                    norm1: Norm::from(&l.norm1, d, &format!("decoder.{i}.norm1"))?,
                    norm2: Norm::from(&l.norm2, d, &format!("decoder.{i}.norm2"))?,
                    norm3: Norm::from(&l.norm3, d, &format!("decoder.{i}.norm3"))?,
                })
            })
            .collect::<Result<Vec<_>, LearnError>>()?;
        let (k, h, heads) = (c.history, c.horizon, c.heads);
        let len = k.max(h);
        let s = Scratch {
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
        };
        Ok(Self {
            feature_embedding: dense(
                &model.feature_embedding,
                c.feature_dim,
                d,
                "feature_embedding".into(),
            )?,
            control_embedding: dense(
                &model.control_embedding,
                c.control_dim,
                d,
                "control_embedding".into(),
            )?,
            encoder,
            encoder_norm: Norm::from(&model.encoder_norm, d, "encoder_norm")?,
            decoder,
            decoder_norm: Norm::from(&model.decoder_norm, d, "decoder_norm")?,
            head: dense(&model.head, d, c.control_dim, "head".into())?,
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
        let (d, heads, k, h, m) = (c.d_model, c.heads, c.history, c.horizon, c.control_dim);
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
        let s = &mut self.s;

        // The encoder.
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
            layer.qkv.apply(&s.enc_x, &mut s.enc_qkv);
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
            layer.o.apply(&s.enc_ctx, &mut s.enc_tmp);
            add(&mut s.enc_x, &s.enc_tmp);
            layer.norm1.apply(&mut s.enc_x);
            layer.up.apply(&s.enc_x, &mut s.enc_hidden);
            relu(&mut s.enc_hidden);
            layer.down.apply(&s.enc_hidden, &mut s.enc_tmp);
            add(&mut s.enc_x, &s.enc_tmp);
            layer.norm2.apply(&mut s.enc_x);
        }
        self.encoder_norm.apply(&mut s.enc_x);

        // The encoder output's keys and values, once per decoder layer, folded with the
        // query and output projections.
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

        // The decoder, one token at a time.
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

/// The MLP's batch-1 path: each layer a dense matrix–vector product (ReLU after the hidden ones),
/// every buffer allocated in [`FastMlp::new`].
#[derive(Debug, Clone)]
pub struct FastMlp {
    config: TransformerConfig,
    layers: Vec<Dense>,
    head: Dense,
    a: Vec<f32>,
    b: Vec<f32>,
    /// Indices of a hidden layer's nonzero entries, d.
    nonzero: Vec<usize>,
}

impl FastMlp {
    /// Copies the weights of `model` and allocates the scratch buffers.
    pub fn new(model: &Mlp) -> Result<Self, LearnError> {
        let c = model.config.clone();
        c.validate()?;
        let (d, input) = (c.d_model, c.history * c.feature_dim);
        let layers = model
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| Dense::from(l, if i == 0 { input } else { d }, d, &format!("mlp.{i}")))
            .collect::<Result<Vec<_>, LearnError>>()?;
        let head = Dense::from(&model.head, d, c.horizon * c.control_dim, "mlp.head")?;
        Ok(Self {
            layers,
            head,
            a: vec![0.0; d],
            b: vec![0.0; d],
            nonzero: vec![0; d],
            config: c,
        })
    }

    /// `src`: k × F normalised features; writes H × m normalised controls into `out`.
    /// Allocates nothing.
    ///
    /// # Panics
    /// If `src` is not k·F long or `out` not H·m.
    pub fn predict(&mut self, src: &[f32], out: &mut [f32]) {
        let c = &self.config;
        assert_eq!(
            src.len(),
            c.history * c.feature_dim,
            "FastMlp::predict: `src` must hold k × F features"
        );
        assert_eq!(
            out.len(),
            c.horizon * c.control_dim,
            "FastMlp::predict: `out` must hold H × m controls"
        );
        let (first, rest) = self
            .layers
            .split_first()
            .expect("an MLP has a hidden layer");
        first.apply(src, &mut self.a);
        relu(&mut self.a);
        // After a ReLU about half the inputs are zero: the later layers read only the
        // rows of the others (their weights come from L2, so the rows skipped are the
        // time saved).
        for layer in rest {
            layer
                .w
                .apply_sparse(&layer.b, &self.a, &mut self.b, &mut self.nonzero);
            relu(&mut self.b);
            std::mem::swap(&mut self.a, &mut self.b);
        }
        self.head
            .w
            .apply_sparse(&self.head.b, &self.a, out, &mut self.nonzero);
    }
}

/// A learned proposal's batch-1 inference: the transformer's or the MLP's.
// One per planner, never in a collection: the size of the larger variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Predictor {
    /// [`FastPredictor`].
    Transformer(FastPredictor),
    /// [`FastMlp`].
    Mlp(FastMlp),
}

impl Predictor {
    /// The fast path of `network`.
    pub fn new(network: &Network) -> Result<Self, LearnError> {
        Ok(match network {
            Network::Transformer(t) => Predictor::Transformer(FastPredictor::new(t)?),
            Network::Mlp(m) => Predictor::Mlp(FastMlp::new(m)?),
        })
    }

    /// `src`: k × F normalised features; writes the H × m normalised plan into `out`.
    pub fn predict(&mut self, src: &[f32], out: &mut [f32]) {
        match self {
            Predictor::Transformer(p) => p.predict(src, out),
            Predictor::Mlp(p) => p.predict(src, out),
        }
    }
}

/// Builds a model of `config` with fresh random weights and returns the median
/// milliseconds of [`Predictor::predict`] over `iterations` calls (after one warm-up
/// call) on a fixed random history.
pub fn benchmark(config: &TransformerConfig, iterations: usize) -> Result<f64, LearnError> {
    config.validate()?;
    if iterations == 0 {
        return Err(LearnError::InvalidConfig {
            field: "iterations".into(),
            reason: "must be at least 1".into(),
        });
    }
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = Network::new(config, vb).map_err(compute)?;
    let mut fast = Predictor::new(&model)?;
    let mut rng = Stream::new(0x5EED);
    let src: Vec<f32> = (0..config.history * config.feature_dim)
        .map(|_| rng.next_f64() as f32)
        .collect();
    let mut out = vec![0.0f32; config.horizon * config.control_dim];
    fast.predict(&src, &mut out);
    let mut times: Vec<f64> = (0..iterations)
        .map(|_| {
            let start = Instant::now();
            fast.predict(std::hint::black_box(&src), &mut out);
            std::hint::black_box(&out);
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let n = times.len();
    Ok(if n % 2 == 1 {
        times[n / 2]
    } else {
        0.5 * (times[n / 2 - 1] + times[n / 2])
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::shift_right;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    fn config(d: usize, heads: usize, enc: usize, dec: usize, ff: usize) -> TransformerConfig {
        TransformerConfig {
            architecture: Default::default(),
            d_model: d,
            heads,
            encoder_layers: enc,
            decoder_layers: dec,
            feed_forward: ff,
            dropout: 0.1,
            feature_dim: 7,
            history: 5,
            horizon: 6,
            control_dim: 2,
        }
    }

    fn small() -> TransformerConfig {
        config(32, 4, 2, 2, 64)
    }

    fn odd() -> TransformerConfig {
        TransformerConfig {
            feature_dim: 11,
            horizon: 7,
            ..config(24, 3, 1, 3, 40)
        }
    }

    fn single_head() -> TransformerConfig {
        config(16, 1, 1, 3, 24)
    }

    /// A model with seeded weights: linear layers uniform with variance ≈ 1/fan-in,
    /// layer norms with gains in [0.5, 2] and biases in [−0.5, 0.5] so their affine
    /// parts matter.
    fn model(
        config: &TransformerConfig,
        seed: u64,
    ) -> Result<Transformer, Box<dyn std::error::Error>> {
        let varmap = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = Transformer::new(config, vb)?;
        let data = varmap.data().lock().expect("varmap lock");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        let mut rng = Stream::new(seed);
        for name in names {
            let var = &data[name];
            let dims = var.dims().to_vec();
            let n: usize = dims.iter().product();
            let (low, high) = if name.contains("norm") {
                if name.ends_with(".weight") {
                    (0.5, 2.0)
                } else {
                    (-0.5, 0.5)
                }
            } else if name.ends_with(".weight") {
                let a = (3.0 / dims[1] as f64).sqrt();
                (-a, a)
            } else {
                (-0.2, 0.2)
            };
            let v: Vec<f32> = (0..n).map(|_| rng.uniform(low, high) as f32).collect();
            var.set(&Tensor::from_vec(v, dims, &Device::Cpu)?)?;
        }
        Ok(model)
    }

    fn history(config: &TransformerConfig, seed: u64) -> Vec<f32> {
        let mut rng = Stream::new(seed);
        (0..config.history * config.feature_dim)
            .map(|_| rng.next_f64() as f32)
            .collect()
    }

    fn fast(p: &mut FastPredictor, src: &[f32]) -> Vec<f32> {
        let c = p.config();
        let mut out = vec![f32::NAN; c.horizon * c.control_dim];
        p.predict(src, &mut out);
        out
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn infer_matches_candle_predict() -> TestResult {
        for (i, c) in [small(), odd(), single_head()].into_iter().enumerate() {
            let model = model(&c, 100 + i as u64)?;
            let mut p = FastPredictor::new(&model)?;
            assert_eq!(p.config(), &c);
            for seed in 0..4 {
                let src = history(&c, 1000 * i as u64 + seed);
                let got = fast(&mut p, &src);
                let t = Tensor::from_vec(src.clone(), (1, c.history, c.feature_dim), &Device::Cpu)?;
                let want = model.predict(&t)?.flatten_all()?.to_vec1::<f32>()?;
                let diff = max_diff(&got, &want);
                assert!(
                    diff <= 1e-4,
                    "config {i}, input {seed}: |fast − candle| = {diff}\n{got:?}\n{want:?}"
                );
                // The outputs must vary, or the comparison would prove little.
                let spread = got.iter().fold(0.0f32, |a, v| a.max((v - got[0]).abs()));
                assert!(spread > 1e-3, "config {i}: outputs are all alike: {got:?}");
            }
        }
        Ok(())
    }

    #[test]
    fn infer_matches_teacher_forced_forward() -> TestResult {
        for (i, c) in [small(), odd()].into_iter().enumerate() {
            let model = model(&c, 200 + i as u64)?;
            let mut p = FastPredictor::new(&model)?;
            for seed in 0..3 {
                let src = history(&c, 7 + seed);
                let got = fast(&mut p, &src);
                let (k, h, m) = (c.history, c.horizon, c.control_dim);
                let src = Tensor::from_vec(src, (1, k, c.feature_dim), &Device::Cpu)?;
                let plan = Tensor::from_vec(got.clone(), (1, h, m), &Device::Cpu)?;
                let tgt = shift_right(&plan)?;
                let want = model
                    .forward(&src, &tgt, &mut None)?
                    .flatten_all()?
                    .to_vec1::<f32>()?;
                let diff = max_diff(&got, &want);
                assert!(
                    diff <= 1e-4,
                    "config {i}, input {seed}: |fast − forward| = {diff}"
                );
            }
        }
        Ok(())
    }

    #[test]
    fn infer_resets_its_cache_between_calls() -> TestResult {
        let c = small();
        let model = model(&c, 300)?;
        let mut p = FastPredictor::new(&model)?;
        let a = history(&c, 1);
        let b = history(&c, 2);
        let first = fast(&mut p, &a);
        assert!(first.iter().all(|v| v.is_finite()));
        let other = fast(&mut p, &b);
        assert_eq!(
            fast(&mut p, &a),
            first,
            "a repeated input must give the same plan"
        );
        assert!(
            max_diff(&first, &other) > 1e-4,
            "another input must give another plan"
        );
        Ok(())
    }

    #[test]
    #[should_panic(expected = "`src` must hold k × F")]
    fn infer_rejects_a_wrong_history_length() {
        let c = small();
        let mut p = FastPredictor::new(&model(&c, 1).expect("model")).expect("predictor");
        let mut out = vec![0.0; c.horizon * c.control_dim];
        p.predict(&vec![0.0; c.history * c.feature_dim - 1], &mut out);
    }

    #[test]
    #[should_panic(expected = "`out` must hold H × m")]
    fn infer_rejects_a_wrong_output_length() {
        let c = small();
        let mut p = FastPredictor::new(&model(&c, 1).expect("model")).expect("predictor");
        let mut out = vec![0.0; c.horizon * c.control_dim + 1];
        p.predict(&vec![0.0; c.history * c.feature_dim], &mut out);
    }

    #[test]
    fn infer_benchmark_reports_a_time() -> TestResult {
        let ms = benchmark(&small(), 3)?;
        assert!(ms.is_finite() && ms > 0.0, "{ms}");
        assert!(benchmark(&small(), 0).is_err());
        Ok(())
    }
}
