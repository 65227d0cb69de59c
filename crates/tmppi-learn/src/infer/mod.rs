//! A lean batch-1 inference path for the [`Transformer`](crate::model::Transformer): the weights copied into plain
//! `f32` buffers, hand-written matrix–vector products, and a key/value cache for the
//! decoder's self-attention, so that each autoregressive step costs one pass over the
//! decoder's weights instead of a recomputation of the whole prefix.
//!
//! [`FastPredictor::predict`] computes what
//! [`Transformer::predict`](crate::model::Transformer::predict) computes for one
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

use candle_core::{DType, Device};
use tmppi::noise::Stream;

use crate::LearnError;
use crate::model::{Network, TransformerConfig};

mod kernels;
mod mlp;
mod transformer;

pub use mlp::FastMlp;
pub use transformer::FastPredictor;

fn compute(e: candle_core::Error) -> LearnError {
    LearnError::Compute(e.to_string())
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
    use crate::model::{Transformer, shift_right};
    use candle_core::Tensor;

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
