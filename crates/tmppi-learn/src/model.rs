//! The learned proposal's networks (candle): the study's encoder–decoder transformer, as
//! PyTorch's `nn.Transformer` (post-layer-norm, ReLU feed-forward, a final layer norm
//! after each stack), and a multilayer perceptron ([`Architecture::Mlp`]) that maps the
//! flattened history to the whole plan in one pass; [`Network`] is either.
//!
//! Embeddings are linear per side (features → d, controls → d) multiplied by √d, plus
//! the sinusoidal encoding P[pos, 2i] = sin(pos / 10000^(2i/d)),
//! P[pos, 2i+1] = cos(pos / 10000^(2i/d)). The decoder's self-attention is causal; a
//! final linear layer maps d → m.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::{LayerNorm, Linear, VarBuilder, layer_norm, linear};
use serde::{Deserialize, Serialize};
use tmppi::noise::Stream;

use crate::LearnError;

/// Which network a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Architecture {
    /// The study's encoder–decoder transformer, decoding the plan autoregressively.
    #[default]
    Transformer,
    /// A multilayer perceptron: the k × F history, flattened → `encoder_layers` hidden
    /// ReLU layers of width `d_model` → the H × m plan, in one pass (`heads`,
    /// `decoder_layers` and `feed_forward` are not used).
    Mlp,
}

impl Architecture {
    /// Whether it is the transformer (the default, left out of the files).
    pub fn is_transformer(&self) -> bool {
        *self == Architecture::Transformer
    }
}

/// The model's sizes and the problem it is for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformerConfig {
    /// The network (the transformer unless recorded).
    #[serde(default, skip_serializing_if = "Architecture::is_transformer")]
    pub architecture: Architecture,
    /// d_model (an MLP's hidden width).
    pub d_model: usize,
    /// Attention heads (divides d_model).
    pub heads: usize,
    /// Encoder layers (an MLP's hidden layers).
    pub encoder_layers: usize,
    /// Decoder layers.
    pub decoder_layers: usize,
    /// Width of the feed-forward layers.
    pub feed_forward: usize,
    /// Dropout probability during training.
    pub dropout: f32,
    /// F: length of a feature vector.
    pub feature_dim: usize,
    /// k: feature vectors in the history (encoder length).
    pub history: usize,
    /// H: steps of a plan (decoder length).
    pub horizon: usize,
    /// m: controls per step.
    pub control_dim: usize,
}

impl TransformerConfig {
    /// Checks the sizes.
    pub fn validate(&self) -> std::result::Result<(), LearnError> {
        let bad = |field: &str, reason: String| {
            Err(LearnError::InvalidConfig {
                field: format!("model.{field}"),
                reason,
            })
        };
        for (field, v) in [
            ("d_model", self.d_model),
            ("heads", self.heads),
            ("encoder_layers", self.encoder_layers),
            ("decoder_layers", self.decoder_layers),
            ("feed_forward", self.feed_forward),
            ("feature_dim", self.feature_dim),
            ("history", self.history),
            ("horizon", self.horizon),
            ("control_dim", self.control_dim),
        ] {
            if v == 0 {
                return bad(field, "must be at least 1".into());
            }
            // Far beyond any model this crate trains; keeps the counts below from
            // overflowing.
            if v > 1 << 20 {
                return bad(field, format!("must be at most {}, got {v}", 1 << 20));
            }
        }
        if self.architecture.is_transformer() && !self.d_model.is_multiple_of(self.heads) {
            return bad(
                "heads",
                format!(
                    "{} heads do not divide d_model = {}",
                    self.heads, self.d_model
                ),
            );
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(
                "dropout",
                format!("must lie in [0, 1), got {}", self.dropout),
            );
        }
        // Training holds the weights, their gradients and Adam's two moments: 16 bytes
        // a parameter, before any activation.
        let need = self.parameters() as f64 * 16.0;
        if let Some(have) = tmppi::available_memory()
            && need > have as f64
        {
            return bad(
                "d_model / feed_forward / encoder_layers / decoder_layers",
                format!(
                    "d_model = {}, feed_forward = {}, encoder_layers = {} and decoder_layers = {} \
                     make {:.3e} parameters, {:.1} GiB to train; the machine has {:.1} GiB available",
                    self.d_model,
                    self.feed_forward,
                    self.encoder_layers,
                    self.decoder_layers,
                    self.parameters() as f64,
                    need / f64::from(1u32 << 30),
                    have as f64 / f64::from(1u32 << 30)
                ),
            );
        }
        Ok(())
    }

    /// Number of trainable parameters.
    pub fn parameters(&self) -> usize {
        let (d, f) = (self.d_model, self.feed_forward);
        let linear = |i: usize, o: usize| i * o + o;
        if self.architecture == Architecture::Mlp {
            return linear(self.history * self.feature_dim, d)
                + (self.encoder_layers - 1) * linear(d, d)
                + linear(d, self.horizon * self.control_dim);
        }
        let attention = 4 * linear(d, d);
        let norm = 2 * d;
        let ff = linear(d, f) + linear(f, d);
        let encoder = self.encoder_layers * (attention + ff + 2 * norm);
        let decoder = self.decoder_layers * (2 * attention + ff + 3 * norm);
        linear(self.feature_dim, d)
            + linear(self.control_dim, d)
            + encoder
            + decoder
            + 2 * norm
            + linear(d, self.control_dim)
    }
}

/// The sinusoidal positional encoding, `len × d`.
pub fn positional_encoding(len: usize, d: usize) -> Vec<f32> {
    let mut p = vec![0.0f32; len * d];
    for pos in 0..len {
        for i in 0..d.div_ceil(2) {
            let angle = pos as f64 / 10000f64.powf((2 * i) as f64 / d as f64);
            p[pos * d + 2 * i] = angle.sin() as f32;
            if 2 * i + 1 < d {
                p[pos * d + 2 * i + 1] = angle.cos() as f32;
            }
        }
    }
    p
}

/// Inverted dropout with a seeded mask; `None` is evaluation mode.
fn dropout(x: &Tensor, p: f32, rng: &mut Option<Stream>) -> Result<Tensor> {
    let Some(rng) = rng.as_mut() else {
        return Ok(x.clone());
    };
    if p == 0.0 {
        return Ok(x.clone());
    }
    let keep = 1.0 - p;
    let threshold = (keep as f64 * u64::MAX as f64) as u64;
    let scale = 1.0 / keep;
    let mask: Vec<f32> = (0..x.elem_count())
        .map(|_| {
            if rng.next_u64() < threshold {
                scale
            } else {
                0.0
            }
        })
        .collect();
    x.mul(&Tensor::from_vec(mask, x.shape(), x.device())?)
}

/// Multi-head attention with separate query, key, value and output projections.
#[derive(Debug, Clone)]
pub struct Attention {
    /// Query projection.
    pub q: Linear,
    /// Key projection.
    pub k: Linear,
    /// Value projection.
    pub v: Linear,
    /// Output projection.
    pub o: Linear,
    heads: usize,
}

impl Attention {
    fn new(d: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            q: linear(d, d, vb.pp("q"))?,
            k: linear(d, d, vb.pp("k"))?,
            v: linear(d, d, vb.pp("v"))?,
            o: linear(d, d, vb.pp("o"))?,
            heads,
        })
    }

    /// Attention of `query` (B × Tq × d) over `memory` (B × Tk × d), with an additive
    /// mask (Tq × Tk) if given.
    fn forward(
        &self,
        query: &Tensor,
        memory: &Tensor,
        mask: Option<&Tensor>,
        p: f32,
        rng: &mut Option<Stream>,
    ) -> Result<Tensor> {
        let (b, tq, d) = query.dims3()?;
        let tk = memory.dim(1)?;
        let dh = d / self.heads;
        let split = |x: Tensor, t: usize| -> Result<Tensor> {
            x.reshape((b, t, self.heads, dh))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = split(self.q.forward(query)?, tq)?;
        let k = split(self.k.forward(memory)?, tk)?;
        let v = split(self.v.forward(memory)?, tk)?;
        let mut scores = (q.matmul(&k.t()?.contiguous()?)? / (dh as f64).sqrt())?;
        if let Some(mask) = mask {
            scores = scores.broadcast_add(mask)?;
        }
        let weights = candle_nn::ops::softmax_last_dim(&scores)?;
        let weights = dropout(&weights, p, rng)?;
        let out = weights.matmul(&v)?.transpose(1, 2)?.reshape((b, tq, d))?;
        self.o.forward(&out)
    }
}

/// The ReLU feed-forward block.
#[derive(Debug, Clone)]
pub struct FeedForward {
    /// d → feed_forward.
    pub up: Linear,
    /// feed_forward → d.
    pub down: Linear,
}

impl FeedForward {
    fn new(d: usize, f: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            up: linear(d, f, vb.pp("up"))?,
            down: linear(f, d, vb.pp("down"))?,
        })
    }

    fn forward(&self, x: &Tensor, p: f32, rng: &mut Option<Stream>) -> Result<Tensor> {
        let h = dropout(&self.up.forward(x)?.relu()?, p, rng)?;
        self.down.forward(&h)
    }
}

/// One encoder layer: x = LN(x + SA(x)); x = LN(x + FF(x)).
#[derive(Debug, Clone)]
pub struct EncoderLayer {
    /// Self-attention.
    pub attention: Attention,
    /// Feed-forward.
    pub feed_forward: FeedForward,
    /// Norm after attention.
    pub norm1: LayerNorm,
    /// Norm after feed-forward.
    pub norm2: LayerNorm,
}

/// One decoder layer: causal self-attention, cross-attention, feed-forward, each
/// followed by a residual and a layer norm.
#[derive(Debug, Clone)]
pub struct DecoderLayer {
    /// Causal self-attention.
    pub self_attention: Attention,
    /// Cross-attention over the encoder output.
    pub cross_attention: Attention,
    /// Feed-forward.
    pub feed_forward: FeedForward,
    /// Norm after self-attention.
    pub norm1: LayerNorm,
    /// Norm after cross-attention.
    pub norm2: LayerNorm,
    /// Norm after feed-forward.
    pub norm3: LayerNorm,
}

/// The whole model.
#[derive(Debug, Clone)]
pub struct Transformer {
    /// The sizes.
    pub config: TransformerConfig,
    /// Features → d.
    pub feature_embedding: Linear,
    /// Controls → d.
    pub control_embedding: Linear,
    /// The encoder stack.
    pub encoder: Vec<EncoderLayer>,
    /// Norm after the encoder stack.
    pub encoder_norm: LayerNorm,
    /// The decoder stack.
    pub decoder: Vec<DecoderLayer>,
    /// Norm after the decoder stack.
    pub decoder_norm: LayerNorm,
    /// d → m.
    pub head: Linear,
    positions: Tensor,
    causal_mask: Tensor,
}

/// Epsilon of every layer norm (PyTorch's default).
pub const LAYER_NORM_EPS: f64 = 1e-5;

impl Transformer {
    /// Builds the model's variables under `vb` (fresh ones with a `VarMap`, or loaded).
    pub fn new(config: &TransformerConfig, vb: VarBuilder) -> Result<Self> {
        let (d, f, h) = (config.d_model, config.feed_forward, config.heads);
        let norm = |vb: VarBuilder| layer_norm(d, LAYER_NORM_EPS, vb);
        let encoder = (0..config.encoder_layers)
            .map(|i| {
                let vb = vb.pp(format!("encoder.{i}"));
                Ok(EncoderLayer {
                    attention: Attention::new(d, h, vb.pp("attention"))?,
                    feed_forward: FeedForward::new(d, f, vb.pp("feed_forward"))?,
                    norm1: norm(vb.pp("norm1"))?,
                    norm2: norm(vb.pp("norm2"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let decoder = (0..config.decoder_layers)
            .map(|i| {
                let vb = vb.pp(format!("decoder.{i}"));
                Ok(DecoderLayer {
                    self_attention: Attention::new(d, h, vb.pp("self_attention"))?,
                    cross_attention: Attention::new(d, h, vb.pp("cross_attention"))?,
                    feed_forward: FeedForward::new(d, f, vb.pp("feed_forward"))?,
                    norm1: norm(vb.pp("norm1"))?,
                    norm2: norm(vb.pp("norm2"))?,
                    norm3: norm(vb.pp("norm3"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let len = config.history.max(config.horizon);
        let device = vb.device().clone();
        let positions = Tensor::from_vec(positional_encoding(len, d), (len, d), &device)?;
        let t = config.horizon;
        let mask: Vec<f32> = (0..t * t)
            .map(|i| {
                if i % t > i / t {
                    f32::NEG_INFINITY
                } else {
                    0.0
                }
            })
            .collect();
        let causal_mask = Tensor::from_vec(mask, (t, t), &device)?;
        Ok(Self {
            feature_embedding: linear(config.feature_dim, d, vb.pp("feature_embedding"))?,
            control_embedding: linear(config.control_dim, d, vb.pp("control_embedding"))?,
            encoder,
            encoder_norm: norm(vb.pp("encoder_norm"))?,
            decoder,
            decoder_norm: norm(vb.pp("decoder_norm"))?,
            head: linear(d, config.control_dim, vb.pp("head"))?,
            positions,
            causal_mask,
            config: config.clone(),
        })
    }

    fn embed(&self, embedding: &Linear, x: &Tensor) -> Result<Tensor> {
        let t = x.dim(1)?;
        let scale = (self.config.d_model as f64).sqrt();
        (embedding.forward(x)? * scale)?.broadcast_add(&self.positions.narrow(0, 0, t)?)
    }

    /// The encoder output (B × k × d) for features `src` (B × k × F, normalised).
    pub fn encode(&self, src: &Tensor, rng: &mut Option<Stream>) -> Result<Tensor> {
        let p = self.config.dropout;
        let mut x = dropout(&self.embed(&self.feature_embedding, src)?, p, rng)?;
        for layer in &self.encoder {
            let a = layer.attention.forward(&x, &x, None, p, rng)?;
            x = layer.norm1.forward(&(x + dropout(&a, p, rng)?)?)?;
            let f = layer.feed_forward.forward(&x, p, rng)?;
            x = layer.norm2.forward(&(x + dropout(&f, p, rng)?)?)?;
        }
        self.encoder_norm.forward(&x)
    }

    /// The controls (B × T × m, normalised) for decoder inputs `tgt` (B × T × m: the
    /// zero start token, then the controls shifted right) and the encoder output.
    pub fn decode(
        &self,
        tgt: &Tensor,
        memory: &Tensor,
        rng: &mut Option<Stream>,
    ) -> Result<Tensor> {
        let p = self.config.dropout;
        let t = tgt.dim(1)?;
        let mask = self.causal_mask.narrow(0, 0, t)?.narrow(1, 0, t)?;
        let mut x = dropout(&self.embed(&self.control_embedding, tgt)?, p, rng)?;
        for layer in &self.decoder {
            let a = layer.self_attention.forward(&x, &x, Some(&mask), p, rng)?;
            x = layer.norm1.forward(&(x + dropout(&a, p, rng)?)?)?;
            let c = layer.cross_attention.forward(&x, memory, None, p, rng)?;
            x = layer.norm2.forward(&(x + dropout(&c, p, rng)?)?)?;
            let f = layer.feed_forward.forward(&x, p, rng)?;
            x = layer.norm3.forward(&(x + dropout(&f, p, rng)?)?)?;
        }
        self.head.forward(&self.decoder_norm.forward(&x)?)
    }

    /// Teacher-forced forward pass: `src` B × k × F, `tgt` B × H × m → B × H × m.
    pub fn forward(&self, src: &Tensor, tgt: &Tensor, rng: &mut Option<Stream>) -> Result<Tensor> {
        let memory = self.encode(src, rng)?;
        self.decode(tgt, &memory, rng)
    }

    /// Autoregressive prediction from the zero start token, recomputing the whole
    /// prefix at every step (the reference the cached path is tested against):
    /// `src` B × k × F → B × H × m.
    pub fn predict(&self, src: &Tensor) -> Result<Tensor> {
        Ok(self.predict_unless(src, &|| false)?.expect("never stopped"))
    }

    /// [`Transformer::predict`], asking `stop` before each decoding step: `None` once it
    /// says stop (a long validation pass answers Ctrl-C between steps).
    pub fn predict_unless(&self, src: &Tensor, stop: &dyn Fn() -> bool) -> Result<Option<Tensor>> {
        let b = src.dim(0)?;
        let m = self.config.control_dim;
        let memory = self.encode(src, &mut None)?;
        let mut tgt = Tensor::zeros((b, 1, m), DType::F32, src.device())?;
        for t in 0..self.config.horizon {
            if stop() {
                return Ok(None);
            }
            let out = self.decode(&tgt, &memory, &mut None)?;
            let next = out.narrow(1, t, 1)?;
            if t + 1 == self.config.horizon {
                return Tensor::cat(&[tgt.narrow(1, 1, t)?, next], 1).map(Some);
            }
            tgt = Tensor::cat(&[tgt, next], 1)?;
        }
        unreachable!("the horizon is at least 1")
    }
}

/// The multilayer perceptron of [`Architecture::Mlp`]: `layers[0]` k·F → d, then d → d,
/// ReLU after each, and `head` d → H·m.
#[derive(Debug, Clone)]
pub struct Mlp {
    /// The sizes.
    pub config: TransformerConfig,
    /// The hidden layers.
    pub layers: Vec<Linear>,
    /// The output layer.
    pub head: Linear,
}

impl Mlp {
    /// Builds the model's variables under `vb`.
    pub fn new(config: &TransformerConfig, vb: VarBuilder) -> Result<Self> {
        let (d, input) = (config.d_model, config.history * config.feature_dim);
        let layers = (0..config.encoder_layers)
            .map(|i| linear(if i == 0 { input } else { d }, d, vb.pp(format!("mlp.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        let head = linear(d, config.horizon * config.control_dim, vb.pp("mlp.head"))?;
        Ok(Self {
            config: config.clone(),
            layers,
            head,
        })
    }

    /// `src` B × k × F (normalised) → B × H × m, with dropout after each hidden layer
    /// in training (`rng` given).
    pub fn forward(&self, src: &Tensor, rng: &mut Option<Stream>) -> Result<Tensor> {
        let c = &self.config;
        let b = src.dim(0)?;
        let mut x = src.reshape((b, c.history * c.feature_dim))?;
        for layer in &self.layers {
            x = dropout(&layer.forward(&x)?.relu()?, c.dropout, rng)?;
        }
        self.head
            .forward(&x)?
            .reshape((b, c.horizon, c.control_dim))
    }
}

/// A learned proposal's network: the transformer or the MLP, as its config says.
#[derive(Debug, Clone)]
pub enum Network {
    /// The study's transformer.
    Transformer(Transformer),
    /// The one-pass MLP.
    Mlp(Mlp),
}

impl Network {
    /// Builds the network `config.architecture` names under `vb`.
    pub fn new(config: &TransformerConfig, vb: VarBuilder) -> Result<Self> {
        Ok(match config.architecture {
            Architecture::Transformer => Network::Transformer(Transformer::new(config, vb)?),
            Architecture::Mlp => Network::Mlp(Mlp::new(config, vb)?),
        })
    }

    /// Its sizes.
    pub fn config(&self) -> &TransformerConfig {
        match self {
            Network::Transformer(t) => &t.config,
            Network::Mlp(m) => &m.config,
        }
    }

    /// The training pass: teacher-forced for the transformer (`tgt`, the targets, are
    /// shifted right for it), one pass for the MLP (which never sees `tgt`).
    pub fn forward(&self, src: &Tensor, tgt: &Tensor, rng: &mut Option<Stream>) -> Result<Tensor> {
        match self {
            Network::Transformer(t) => t.forward(src, &shift_right(tgt)?, rng),
            Network::Mlp(m) => m.forward(src, rng),
        }
    }

    /// The plan as at run time: autoregressive for the transformer, one pass for the MLP.
    pub fn predict(&self, src: &Tensor) -> Result<Tensor> {
        match self {
            Network::Transformer(t) => t.predict(src),
            Network::Mlp(m) => m.forward(src, &mut None),
        }
    }

    /// [`Network::predict`], asking `stop` before each of the transformer's decoding
    /// steps ([`Transformer::predict_unless`]): `None` once it says stop.
    pub fn predict_unless(&self, src: &Tensor, stop: &dyn Fn() -> bool) -> Result<Option<Tensor>> {
        match self {
            Network::Transformer(t) => t.predict_unless(src, stop),
            Network::Mlp(m) => m.forward(src, &mut None).map(Some),
        }
    }
}

/// The Huber (smooth-L1) loss, mean over elements: q²/(2δ) + (|e| − q) with
/// q = min(|e|, δ). δ = 1 is the study's (½·MSE on targets scaled to [0, 1], so the
/// model learns the conditional mean); δ = 0 is L1 (the conditional median).
pub fn huber_loss(prediction: &Tensor, target: &Tensor, delta: f32) -> Result<Tensor> {
    let abs = (prediction - target)?.abs()?;
    if delta == 0.0 {
        return abs.mean_all();
    }
    let quadratic = abs.clamp(0.0f32, delta)?;
    let linear = (&abs - &quadratic)?;
    ((quadratic.sqr()? * (0.5 / delta as f64))? + linear)?.mean_all()
}

/// The decoder input for targets `plans` (B × H × m): a zero start token, then the
/// targets shifted right by one.
pub fn shift_right(plans: &Tensor) -> Result<Tensor> {
    let (b, h, m) = plans.dims3()?;
    let zero = Tensor::zeros((b, 1, m), plans.dtype(), plans.device())?;
    Tensor::cat(&[zero, plans.narrow(1, 0, h - 1)?], 1)
}
