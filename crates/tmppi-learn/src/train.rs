//! Teacher-forced training with the Huber loss (δ = 1), Adam, early stopping on the
//! validation loss, best weights kept, and resumption from the last checkpoint.
//!
//! The model folder holds `model.safetensors` (the best weights), `config.json` (sizes,
//! task, training settings, results), `normaliser.json`, `history.csv`, and while
//! training `checkpoint.safetensors` + `train_state.json` (weights, Adam moments and
//! the loop's state after the last finished epoch).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use tmppi::noise::Stream;
use tmppi_envs::episode::FeatureLayout;

use crate::LearnError;
use crate::dataset::{Dataset, NORMALISERS, Normalisers, VALIDATION_SHARE};
use crate::files::{
    FolderKind, claim_folder, read_verified, sha256_hex, sha256_of_file, write_atomic, write_json,
};
use crate::model::{Architecture, Network, TransformerConfig, huber_loss};

/// Version of the model folder's format.
pub const MODEL_FORMAT_VERSION: u32 = 4;
/// The best weights.
pub const WEIGHTS: &str = "model.safetensors";
/// The model's config and results.
pub const CONFIG: &str = "config.json";
/// Per-epoch losses.
pub const HISTORY_CSV: &str = "history.csv";
/// Checkpoints are named by their epoch, `checkpoint-00007.safetensors`: the training
/// state names the one it belongs to, so the two never disagree (see [`WritePoint`]).
const CHECKPOINT_PREFIX: &str = "checkpoint-";
const STATE: &str = "train_state.json";

/// The checkpoint file of `epoch`.
fn checkpoint_file(epoch: usize) -> String {
    format!("{CHECKPOINT_PREFIX}{epoch:05}.safetensors")
}

/// The writes that end an epoch, in order. A run killed after any of them resumes
/// exactly: the state names its checkpoint (with its SHA-256), the previous checkpoint
/// is removed only after the new state is in place, and a killed epoch is run again
/// from the state before it, deterministically, rewriting the same files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WritePoint {
    /// The best weights so far (only in an epoch that improved).
    BestWeights,
    /// The new checkpoint (weights and Adam's moments).
    Checkpoint,
    /// The training state, naming the new checkpoint.
    State,
    /// The previous checkpoint removed.
    OldCheckpointRemoved,
    /// `history.csv`.
    History,
}

/// Model sizes and optimisation settings (a profile's `train` section; every field is
/// required there).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSettings {
    /// The network: the study's transformer unless `architecture = "mlp"` (then
    /// `d_model` is its width and `encoder_layers` its hidden layers).
    #[serde(default, skip_serializing_if = "Architecture::is_transformer")]
    pub architecture: Architecture,
    /// d_model.
    pub d_model: usize,
    /// Attention heads.
    pub heads: usize,
    /// Encoder layers.
    pub encoder_layers: usize,
    /// Decoder layers.
    pub decoder_layers: usize,
    /// Feed-forward width.
    pub feed_forward: usize,
    /// Dropout probability.
    pub dropout: f32,
    /// Examples per batch.
    pub batch_size: usize,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// The most epochs.
    pub epochs: usize,
    /// Stop after this many epochs without a better validation loss.
    pub patience: usize,
    /// Seed of the initial weights, the shuffling and the dropout masks.
    pub seed: u64,
    /// δ of the loss ([`huber_loss`]) on the [0, 1]-scaled targets: 1 is the study's
    /// (the conditional mean), 0 is L1 (the median, which keeps plans on their bounds).
    pub huber_delta: f32,
}

impl Default for TrainSettings {
    /// The study's `quick` navigation settings.
    fn default() -> Self {
        Self {
            architecture: Architecture::Transformer,
            d_model: 128,
            heads: 8,
            encoder_layers: 2,
            decoder_layers: 2,
            feed_forward: 512,
            dropout: 0.1,
            batch_size: 128,
            learning_rate: 5e-4,
            epochs: 80,
            patience: 15,
            seed: 0,
            huber_delta: 1.0,
        }
    }
}

impl TrainSettings {
    /// Checks the optimisation fields (the sizes are checked with the model).
    pub fn validate(&self) -> Result<(), LearnError> {
        let bad = |field: &str, reason: String| {
            Err(LearnError::InvalidConfig {
                field: format!("train.{field}"),
                reason,
            })
        };
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        if self.epochs == 0 {
            return bad("epochs", "must be at least 1".into());
        }
        if self.patience == 0 {
            return bad(
                "patience",
                "must be at least 1 (epochs without a better validation loss before stopping)"
                    .into(),
            );
        }
        if !(self.huber_delta.is_finite() && self.huber_delta >= 0.0) {
            return bad(
                "huber_delta",
                format!("must be finite and ≥ 0, got {}", self.huber_delta),
            );
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad(
                "learning_rate",
                format!("must be finite and > 0, got {}", self.learning_rate),
            );
        }
        Ok(())
    }

    /// The model these settings build for a dataset's dimensions.
    pub fn model(
        &self,
        feature_dim: usize,
        history: usize,
        horizon: usize,
        control_dim: usize,
    ) -> TransformerConfig {
        TransformerConfig {
            architecture: self.architecture,
            d_model: self.d_model,
            heads: self.heads,
            encoder_layers: self.encoder_layers,
            decoder_layers: self.decoder_layers,
            feed_forward: self.feed_forward,
            dropout: self.dropout,
            feature_dim,
            history,
            horizon,
            control_dim,
        }
    }
}

/// Whose plans a model was trained to predict: its role in an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Labels {
    /// The collecting MPPI's own plans, as in the study (TransformerMPPI); `study` on
    /// disk.
    #[serde(rename = "study")]
    Collector,
    /// A strong offline teacher's plans (`collect --teacher`; Teacher-TMPPI).
    Teacher,
}

impl Labels {
    /// The labels of a dataset with or without a teacher.
    pub fn of_dataset(teacher: bool) -> Self {
        if teacher {
            Self::Teacher
        } else {
            Self::Collector
        }
    }

    /// The argument that gives a model of these labels to an evaluation.
    pub fn model_argument(self) -> &'static str {
        match self {
            Labels::Collector => "model",
            Labels::Teacher => "teacher_model",
        }
    }

    /// The role of a model of these labels, in words.
    pub fn model_role(self) -> &'static str {
        match self {
            Labels::Collector => "the study's model",
            Labels::Teacher => "the teacher's model",
        }
    }

    /// What they are, in words.
    pub fn describe(self) -> &'static str {
        match self {
            Labels::Collector => "the study's labels (the collecting MPPI's own plans)",
            Labels::Teacher => "the teacher's labels (a `collect --teacher` dataset)",
        }
    }
}

/// What `config.json` of a model folder holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// [`MODEL_FORMAT_VERSION`].
    pub format_version: u32,
    /// The task it was trained for.
    pub task: String,
    /// Whose plans it was trained on.
    pub labels: Labels,
    /// Sizes and dimensions.
    pub model: TransformerConfig,
    /// How it was trained.
    pub training: TrainSettings,
    /// The dataset folder it was trained on.
    pub dataset: String,
    /// Further dataset folders it was trained on (DAgger rounds).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub more_datasets: Vec<String>,
    /// The feature layout it reads (the dataset's).
    #[serde(default, skip_serializing_if = "FeatureLayout::is_study")]
    pub features: FeatureLayout,
    /// Training and validation examples.
    pub examples: [usize; 2],
    /// Epoch of the kept weights (1-based).
    pub best_epoch: usize,
    /// Their validation loss (normalised space).
    pub best_validation_loss: f64,
    /// Validation loss of predicting the training mean of every output.
    pub mean_baseline_loss: f64,
    /// Validation loss of the kept weights decoding autoregressively, as at run time (not
    /// teacher-forced; absent in models trained before it was measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub autoregressive_validation_loss: Option<f64>,
    /// Epochs run.
    pub epochs_run: usize,
    /// Mean seconds per epoch.
    pub seconds_per_epoch: f64,
    /// The SHA-256 of each file of the model (the weights, the normalisers, the
    /// history), checked when it is loaded.
    pub files: BTreeMap<String, String>,
}

/// What training reports as it goes: each batch (so that a long epoch shows progress)
/// and each finished epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrainEvent<'a> {
    /// A batch of the current epoch's training pass is done.
    Batch(BatchReport),
    /// An epoch is done.
    Epoch(&'a EpochReport),
}

/// Where an epoch's training pass stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchReport {
    /// 1-based epoch.
    pub epoch: usize,
    /// Batches done in it.
    pub done: usize,
    /// Its batches.
    pub batches: usize,
    /// Training examples per second so far in it.
    pub examples_per_second: f64,
}

/// One finished epoch, for progress displays.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochReport {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training loss (with dropout).
    pub train_loss: f64,
    /// Validation loss (no dropout).
    pub validation_loss: f64,
    /// Seconds the epoch took.
    pub seconds: f64,
}

/// The training loop's state after an epoch, for resumption.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrainState {
    model: TransformerConfig,
    training: TrainSettings,
    dataset_examples: [usize; 2],
    history: Vec<EpochReport>,
    best_epoch: usize,
    best_validation_loss: f64,
    adam_step: u64,
    rng: u64,
    finished: bool,
    /// The checkpoint this state belongs to (none before the first epoch) and its
    /// SHA-256.
    checkpoint: Option<(String, String)>,
    /// The SHA-256 of the best weights written so far.
    #[serde(default)]
    best_weights: Option<String>,
}

/// Adam (β = 0.9, 0.999, ε = 1e-8) whose moments can be saved and restored.
struct Adam {
    learning_rate: f64,
    step: u64,
    vars: Vec<(String, Var)>,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
}

impl Adam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    fn new(varmap: &VarMap, learning_rate: f64) -> candle_core::Result<Self> {
        let mut vars: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .expect("the var map lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        Ok(Self {
            first: vars
                .iter()
                .map(|(_, v)| zeros(v))
                .collect::<candle_core::Result<_>>()?,
            second: vars
                .iter()
                .map(|(_, v)| zeros(v))
                .collect::<candle_core::Result<_>>()?,
            vars,
            learning_rate,
            step: 0,
        })
    }

    fn update(&mut self, loss: &Tensor) -> candle_core::Result<()> {
        let grads = loss.backward()?;
        self.step += 1;
        let t = self.step as i32;
        let (c1, c2) = (1.0 - Self::BETA1.powi(t), 1.0 - Self::BETA2.powi(t));
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var) else { continue };
            self.first[i] = ((&self.first[i] * Self::BETA1)? + (g * (1.0 - Self::BETA1))?)?;
            self.second[i] =
                ((&self.second[i] * Self::BETA2)? + (g.sqr()? * (1.0 - Self::BETA2))?)?;
            let step = ((&self.first[i] / c1)? / ((&self.second[i] / c2)?.sqrt()? + Self::EPS)?)?;
            var.set(&(var.as_tensor() - (step * self.learning_rate)?)?)?;
        }
        Ok(())
    }

    fn tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (i, (name, var)) in self.vars.iter().enumerate() {
            out.insert(format!("param.{name}"), var.as_tensor().clone());
            out.insert(format!("adam_m.{name}"), self.first[i].clone());
            out.insert(format!("adam_v.{name}"), self.second[i].clone());
        }
        out
    }

    fn restore(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        path: &Path,
    ) -> Result<(), LearnError> {
        let get = |key: String| {
            tensors
                .get(&key)
                .cloned()
                .ok_or_else(|| LearnError::Corrupt {
                    path: path.to_path_buf(),
                    reason: format!("tensor `{key}` is missing"),
                })
        };
        for (i, (name, var)) in self.vars.iter().enumerate() {
            var.set(&get(format!("param.{name}"))?)
                .map_err(|e| candle(path, e))?;
            self.first[i] = get(format!("adam_m.{name}"))?;
            self.second[i] = get(format!("adam_v.{name}"))?;
        }
        Ok(())
    }
}

/// A candle error about `path`.
pub(crate) fn candle(path: &Path, e: candle_core::Error) -> LearnError {
    LearnError::Corrupt {
        path: path.to_path_buf(),
        reason: candle_message(e),
    }
}

fn compute(e: candle_core::Error) -> LearnError {
    LearnError::Compute(candle_message(e))
}

/// What a candle error says, without the backtrace candle attaches to it when
/// `RUST_BACKTRACE` is set.
pub(crate) fn candle_message(mut e: candle_core::Error) -> String {
    while let candle_core::Error::WithBacktrace { inner, .. } = e {
        e = *inner;
    }
    e.to_string()
}

/// Removes `path`; one already gone is fine.
fn remove_file(path: &Path) -> Result<(), LearnError> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(LearnError::io(path, e)),
        _ => Ok(()),
    }
}

/// Removes every checkpoint file in `out` but `keep`.
fn remove_checkpoints_except(out: &Path, keep: Option<&str>) -> Result<(), LearnError> {
    let entries = std::fs::read_dir(out).map_err(|e| LearnError::io(out, e))?;
    for entry in entries {
        let name = entry.map_err(|e| LearnError::io(out, e))?.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(CHECKPOINT_PREFIX)
            && name.ends_with(".safetensors")
            && Some(&*name) != keep
        {
            remove_file(&out.join(&*name))?;
        }
    }
    Ok(())
}

/// Saves named tensors to `path` atomically (with the folder's default file mode);
/// returns the SHA-256 of what was written.
pub(crate) fn save_tensors(
    tensors: &HashMap<String, Tensor>,
    path: &Path,
) -> Result<String, LearnError> {
    let mut named: Vec<(&String, &Tensor)> = tensors.iter().collect();
    named.sort_by_key(|(name, _)| *name);
    let bytes = safetensors::tensor::serialize(named, None).map_err(|e| LearnError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("cannot serialise the tensors: {e}"),
    })?;
    write_atomic(path, &bytes)?;
    Ok(sha256_hex(&bytes))
}

/// Sets every weight from a seeded stream, as PyTorch initialises `nn.Linear`
/// (U(−1/√in, 1/√in) for weights and biases) and `nn.LayerNorm` (ones, zeros).
fn initialise(varmap: &VarMap, seed: u64) -> candle_core::Result<()> {
    let data = varmap.data().lock().expect("the var map lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = Stream::new(seed ^ 0x696E_6974);
    // Linear biases are bounded by their weight's fan-in.
    let fan_in = |name: &str| -> Option<usize> {
        let prefix = name.strip_suffix(".bias")?;
        data.get(&format!("{prefix}.weight"))
            .map(|w| w.as_tensor().dims()[1])
    };
    for name in names {
        let var = &data[name];
        let dims = var.as_tensor().dims().to_vec();
        let n: usize = dims.iter().product();
        let is_norm = name.contains("norm");
        let values: Vec<f32> = if is_norm {
            vec![if name.ends_with(".weight") { 1.0 } else { 0.0 }; n]
        } else {
            let fan = if dims.len() == 2 {
                dims[1]
            } else {
                fan_in(name).unwrap_or(1)
            };
            let bound = 1.0 / (fan as f64).sqrt();
            (0..n).map(|_| rng.uniform(-bound, bound) as f32).collect()
        };
        var.set(&Tensor::from_vec(values, dims.as_slice(), &Device::Cpu)?)?;
    }
    Ok(())
}

/// Normalised inputs and targets of some examples, as tensors.
struct Split {
    src: Tensor,
    tgt: Tensor,
}

fn normalised_split(data: &Dataset, rows: &[usize], n: &Normalisers) -> candle_core::Result<Split> {
    let m = &data.manifest;
    let (k, f, h, c) = (m.history, m.feature_dim, m.horizon, m.control_dim);
    let mut src = Vec::with_capacity(rows.len() * k * f);
    let mut tgt = Vec::with_capacity(rows.len() * h * c);
    for &i in rows {
        src.extend_from_slice(&data.examples.features[i * k * f..(i + 1) * k * f]);
        tgt.extend_from_slice(&data.examples.plans[i * h * c..(i + 1) * h * c]);
    }
    n.features.transform_rows(&mut src);
    n.controls.transform_rows(&mut tgt);
    Ok(Split {
        src: Tensor::from_vec(src, (rows.len(), k, f), &Device::Cpu)?,
        tgt: Tensor::from_vec(tgt, (rows.len(), h, c), &Device::Cpu)?,
    })
}

/// How a loss over a split decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Decoding {
    /// Fed the targets shifted right (the training loss's decoding).
    TeacherForced,
    /// Fed its own previous outputs, as at run time.
    Autoregressive,
}

/// Mean loss over `split` in evaluation mode, in batches.
fn evaluate(
    model: &Network,
    split: &Split,
    batch: usize,
    delta: f32,
    decoding: Decoding,
) -> candle_core::Result<f64> {
    let n = split.src.dim(0)?;
    let mut total = 0.0;
    for start in (0..n).step_by(batch) {
        let len = batch.min(n - start);
        let src = split.src.narrow(0, start, len)?;
        let tgt = split.tgt.narrow(0, start, len)?;
        let out = match decoding {
            Decoding::TeacherForced => model.forward(&src, &tgt, &mut None)?,
            Decoding::Autoregressive => model.predict(&src)?,
        };
        total += huber_loss(&out, &tgt, delta)?.to_scalar::<f32>()? as f64 * len as f64;
    }
    Ok(total / n.max(1) as f64)
}

/// Validation loss of predicting, for every output element, its training mean.
fn mean_baseline(train: &Split, validation: &Split, delta: f32) -> candle_core::Result<f64> {
    let mean = train.tgt.mean_keepdim(0)?;
    let prediction = mean.broadcast_as(validation.tgt.shape())?.contiguous()?;
    Ok(huber_loss(&prediction, &validation.tgt, delta)?.to_scalar::<f32>()? as f64)
}

const HISTORY_HEADER: &str = "epoch,train_loss,validation_loss,seconds";

fn write_history(out: &Path, history: &[EpochReport]) -> Result<(), LearnError> {
    let mut csv = format!("{HISTORY_HEADER}\n");
    for r in history {
        csv.push_str(&format!(
            "{},{},{},{:.3}\n",
            r.epoch, r.train_loss, r.validation_loss, r.seconds
        ));
    }
    write_atomic(&out.join(HISTORY_CSV), csv.as_bytes())
}

/// Reads `history.csv` back (already verified against its checksum).
fn parse_history(bytes: &[u8], path: &Path) -> Result<Vec<EpochReport>, LearnError> {
    let corrupt = |reason: String| LearnError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let text = std::str::from_utf8(bytes).map_err(|_| corrupt("is not UTF-8 text".into()))?;
    let mut lines = text.lines();
    if lines.next() != Some(HISTORY_HEADER) {
        return Err(corrupt(format!("does not start with `{HISTORY_HEADER}`")));
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let bad = || corrupt(format!("line {} is not four numbers: `{line}`", i + 2));
            let cells: Vec<&str> = line.split(',').collect();
            let [epoch, train, validation, seconds] = cells[..] else {
                return Err(bad());
            };
            Ok(EpochReport {
                epoch: epoch.parse().map_err(|_| bad())?,
                train_loss: train.parse().map_err(|_| bad())?,
                validation_loss: validation.parse().map_err(|_| bad())?,
                seconds: seconds.parse().map_err(|_| bad())?,
            })
        })
        .collect()
}

/// How a training call ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainRun {
    /// Trained from the first epoch.
    Fresh,
    /// Resumed from a killed run's checkpoint.
    Resumed,
    /// The folder already held this model, finished: verified, nothing written.
    AlreadyDone,
}

/// The result of a training run.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The model card written to `config.json`.
    pub card: ModelCard,
    /// Every epoch's losses.
    pub history: Vec<EpochReport>,
    /// Whether this call trained, resumed, or found the model finished.
    pub run: TrainRun,
}

/// The training state of an interrupted run in `out`, if there is one, with Adam (and
/// the weights) restored from the checkpoint it names; other settings than the
/// requested ones are an error naming the first field that differs.
fn load_state(
    state_path: &Path,
    out: &Path,
    config: &TransformerConfig,
    settings: &TrainSettings,
    examples: [usize; 2],
    adam: &mut Adam,
) -> Result<Option<TrainState>, LearnError> {
    if !state_path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(state_path).map_err(|e| LearnError::io(state_path, e))?;
    let old: TrainState = serde_json::from_str(&text).map_err(|e| LearnError::Parse {
        source_name: state_path.display().to_string(),
        message: e.to_string(),
    })?;
    let made = |m: &TransformerConfig, t: &TrainSettings, e: [usize; 2]| serde_json::json!({ "model": m, "training": t, "dataset_examples": e });
    if let Some((field, on_disk, requested)) = crate::first_difference(
        &made(&old.model, &old.training, old.dataset_examples),
        &made(config, settings, examples),
    ) {
        return Err(LearnError::Mismatch {
            path: state_path.to_path_buf(),
            field,
            on_disk,
            requested,
        });
    }
    if let Some((file, sha256)) = &old.checkpoint {
        let checkpoint = out.join(file);
        let bytes = read_verified(&checkpoint, sha256)?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| candle(&checkpoint, e))?;
        adam.restore(&tensors, &checkpoint)?;
    }
    adam.step = old.adam_step;
    Ok(Some(old))
}

/// One pass over the training examples in a shuffled `order`, in batches: the mean
/// training loss; `batch_done(done, batches, examples per second)` after each batch.
fn train_pass(
    model: &Network,
    adam: &mut Adam,
    split: &Split,
    order: &[u32],
    settings: &TrainSettings,
    dropout_rng: &mut Option<Stream>,
    batch_done: &mut dyn FnMut(usize, usize, f64),
) -> Result<f64, LearnError> {
    let (mut total, delta) = (0.0, settings.huber_delta);
    let batches = order.len().div_ceil(settings.batch_size);
    let started = Instant::now();
    for (i, chunk) in order.chunks(settings.batch_size).enumerate() {
        crate::interrupt::check()?;
        let index = Tensor::from_slice(chunk, chunk.len(), &Device::Cpu).map_err(compute)?;
        let mut step = || -> candle_core::Result<f64> {
            let src = split.src.index_select(&index, 0)?;
            let tgt = split.tgt.index_select(&index, 0)?;
            let out = model.forward(&src, &tgt, dropout_rng)?;
            let loss = huber_loss(&out, &tgt, delta)?;
            adam.update(&loss)?;
            Ok(loss.to_scalar::<f32>()? as f64)
        };
        total += step().map_err(compute)? * chunk.len() as f64;
        let seen = (i * settings.batch_size + chunk.len()) as f64;
        batch_done(
            i + 1,
            batches,
            seen / started.elapsed().as_secs_f64().max(1e-9),
        );
    }
    Ok(total / order.len().max(1) as f64)
}

/// Trains a model on `data` into the folder `out`, resuming from its checkpoint if it
/// holds one made with the same settings. `progress` sees every batch and every finished
/// epoch.
pub fn train(
    data: &Dataset,
    settings: &TrainSettings,
    out: &Path,
    progress: &mut dyn FnMut(TrainEvent),
) -> Result<TrainOutcome, LearnError> {
    train_with_hook(data, settings, out, progress, &mut |_, _| {})
}

/// 0 … n − 1 in the order of a Fisher–Yates shuffle drawn from `rng`.
fn shuffled(n: usize, rng: &mut Stream) -> Vec<u32> {
    let mut order: Vec<u32> = (0..n as u32).collect();
    for i in (1..n).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    order
}

/// Saves the current weights of `varmap` to `path`; returns their SHA-256.
fn save_weights(varmap: &VarMap, path: &Path) -> Result<String, LearnError> {
    let tensors = varmap
        .data()
        .lock()
        .expect("lock")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    save_tensors(&tensors, path)
}

/// Writes the finished model's normalisers and `config.json` (its card, with the
/// checksums of the weights and the normalisers); `losses` are the mean baseline's and
/// the autoregressive validation loss.
fn write_card(
    data: &Dataset,
    settings: &TrainSettings,
    config: TransformerConfig,
    state: &TrainState,
    losses: [f64; 2],
    normalisers: &Normalisers,
    out: &Path,
) -> Result<ModelCard, LearnError> {
    let weights = state
        .best_weights
        .clone()
        .ok_or_else(|| LearnError::Corrupt {
            path: out.join(STATE),
            reason: "records no checksum of the best weights: train into a new folder".into(),
        })?;
    let mut files = BTreeMap::from([
        (WEIGHTS.to_string(), weights),
        (
            NORMALISERS.to_string(),
            normalisers.save(&out.join(NORMALISERS))?,
        ),
    ]);
    write_history(out, &state.history)?;
    files.insert(
        HISTORY_CSV.to_string(),
        sha256_of_file(&out.join(HISTORY_CSV))?,
    );
    let m = &data.manifest;
    let card = ModelCard {
        format_version: MODEL_FORMAT_VERSION,
        task: m.task.clone(),
        labels: Labels::of_dataset(m.teacher.is_some()),
        model: config,
        training: settings.clone(),
        dataset: data.dir.display().to_string(),
        more_datasets: data.more.iter().map(|d| d.display().to_string()).collect(),
        features: m.features,
        examples: state.dataset_examples,
        best_epoch: state.best_epoch,
        best_validation_loss: state.best_validation_loss,
        mean_baseline_loss: losses[0],
        autoregressive_validation_loss: Some(losses[1]),
        epochs_run: state.history.len(),
        seconds_per_epoch: state.history.iter().map(|r| r.seconds).sum::<f64>()
            / state.history.len().max(1) as f64,
        files,
    };
    let mut text = serde_json::to_string_pretty(&card).expect("card serialises");
    text.push('\n');
    write_atomic(&out.join(CONFIG), text.as_bytes())?;
    Ok(card)
}

/// [`train`], calling `after_write(epoch, point)` after each write of an epoch's write
/// sequence: the tests kill a run there and check that it resumes exactly.
pub fn train_with_hook(
    data: &Dataset,
    settings: &TrainSettings,
    out: &Path,
    progress: &mut dyn FnMut(TrainEvent),
    after_write: &mut dyn FnMut(usize, WritePoint),
) -> Result<TrainOutcome, LearnError> {
    settings.validate()?;
    let m = &data.manifest;
    let config = settings.model(m.feature_dim, m.history, m.horizon, m.control_dim);
    config.validate()?;
    let (train_rows, validation_rows) = data.split(VALIDATION_SHARE);
    if train_rows.is_empty() || validation_rows.is_empty() {
        return Err(LearnError::InvalidConfig {
            field: "dataset".into(),
            reason: "training needs examples on both sides of the split (at least two maps)".into(),
        });
    }
    let examples = [train_rows.len(), validation_rows.len()];
    let _claim = claim_folder(out, FolderKind::Model)?;
    if out.join(CONFIG).exists() {
        return finished_model(out, data, settings, &config, examples);
    }
    let normalisers = data.normalisers.clone();
    let train_split = normalised_split(data, &train_rows, &normalisers).map_err(compute)?;
    let validation_split =
        normalised_split(data, &validation_rows, &normalisers).map_err(compute)?;
    let baseline =
        mean_baseline(&train_split, &validation_split, settings.huber_delta).map_err(compute)?;

    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = Network::new(&config, vb).map_err(compute)?;
    initialise(&varmap, settings.seed).map_err(compute)?;
    let mut adam = Adam::new(&varmap, settings.learning_rate).map_err(compute)?;

    let mut state = TrainState {
        model: config.clone(),
        training: settings.clone(),
        dataset_examples: examples,
        history: Vec::new(),
        best_epoch: 0,
        best_validation_loss: f64::INFINITY,
        adam_step: 0,
        rng: settings.seed,
        finished: false,
        checkpoint: None,
        best_weights: None,
    };
    let state_path = out.join(STATE);
    let run = match load_state(&state_path, out, &config, settings, examples, &mut adam)? {
        Some(old) => {
            state = old;
            TrainRun::Resumed
        }
        None => TrainRun::Fresh,
    };
    // A run killed between writing a checkpoint and the state that names it leaves a
    // checkpoint no state names: removed (the epoch runs again and rewrites it).
    remove_checkpoints_except(out, state.checkpoint.as_ref().map(|c| c.0.as_str()))?;

    let mut rng = Stream::new(state.rng);
    let n = train_rows.len();
    while !state.finished {
        let epoch = state.history.len() + 1;
        let started = Instant::now();
        let order = shuffled(n, &mut rng);
        let mut dropout_rng = Some(Stream::new(rng.next_u64()));
        let train_loss = train_pass(
            &model,
            &mut adam,
            &train_split,
            &order,
            settings,
            &mut dropout_rng,
            &mut |done, batches, examples_per_second| {
                progress(TrainEvent::Batch(BatchReport {
                    epoch,
                    done,
                    batches,
                    examples_per_second,
                }))
            },
        )?;
        let validation_loss = evaluate(
            &model,
            &validation_split,
            512,
            settings.huber_delta,
            Decoding::TeacherForced,
        )
        .map_err(compute)?;
        if !(train_loss.is_finite() && validation_loss.is_finite()) {
            return Err(LearnError::InvalidConfig {
                field: "train.learning_rate".into(),
                reason: format!(
                    "training diverged at epoch {epoch} (training loss {train_loss}, validation \
                     loss {validation_loss}); try a smaller learning rate"
                ),
            });
        }
        let report = EpochReport {
            epoch,
            train_loss,
            validation_loss,
            seconds: started.elapsed().as_secs_f64(),
        };
        if validation_loss < state.best_validation_loss {
            state.best_validation_loss = validation_loss;
            state.best_epoch = epoch;
            state.best_weights = Some(save_weights(&varmap, &out.join(WEIGHTS))?);
            after_write(epoch, WritePoint::BestWeights);
        }
        state.history.push(report);
        state.finished = epoch >= settings.epochs || epoch - state.best_epoch >= settings.patience;
        state.adam_step = adam.step;
        state.rng = rng.next_u64();
        rng = Stream::new(state.rng);
        let file = checkpoint_file(epoch);
        let sha256 = save_tensors(&adam.tensors(), &out.join(&file))?;
        after_write(epoch, WritePoint::Checkpoint);
        let previous = state.checkpoint.replace((file, sha256));
        write_json(&state_path, &state)?;
        after_write(epoch, WritePoint::State);
        if let Some((old, _)) = previous {
            remove_file(&out.join(old))?;
        }
        after_write(epoch, WritePoint::OldCheckpointRemoved);
        write_history(out, &state.history)?;
        after_write(epoch, WritePoint::History);
        progress(TrainEvent::Epoch(&report));
    }

    // The kept weights (as written, checked against their checksum), decoding as at
    // run time.
    let weights = out.join(WEIGHTS);
    let recorded = state.best_weights.as_deref().unwrap_or_default();
    let tensors =
        candle_core::safetensors::load_buffer(&read_verified(&weights, recorded)?, &Device::Cpu)
            .map_err(|e| candle(&weights, e))?;
    for (name, var) in varmap.data().lock().expect("the var map lock").iter() {
        let tensor = tensors.get(name).ok_or_else(|| LearnError::Corrupt {
            path: weights.clone(),
            reason: format!("holds no tensor `{name}`"),
        })?;
        var.set(tensor).map_err(|e| candle(&weights, e))?;
    }
    let autoregressive = evaluate(
        &model,
        &validation_split,
        512,
        settings.huber_delta,
        Decoding::Autoregressive,
    )
    .map_err(compute)?;
    let card = write_card(
        data,
        settings,
        config,
        &state,
        [baseline, autoregressive],
        &normalisers,
        out,
    )?;
    Ok(TrainOutcome {
        card,
        history: state.history,
        run,
    })
}

/// A model folder that already holds a finished model (its `config.json`): verified
/// whole and reported done if it was trained as asked, else an error naming the first
/// difference. A finished model is never trained over.
fn finished_model(
    out: &Path,
    data: &Dataset,
    settings: &TrainSettings,
    config: &TransformerConfig,
    examples: [usize; 2],
) -> Result<TrainOutcome, LearnError> {
    let model = TrainedModel::load(out)?;
    let card = model.card;
    let m = &data.manifest;
    let made = |task: &str, labels: Labels, features, model, training, examples| {
        serde_json::json!({ "task": task, "labels": labels, "features": features,
            "model": model, "training": training, "examples": examples })
    };
    let on_disk = made(
        &card.task,
        card.labels,
        card.features,
        &card.model,
        &card.training,
        card.examples,
    );
    let asked = made(
        &m.task,
        Labels::of_dataset(m.teacher.is_some()),
        m.features,
        config,
        settings,
        examples,
    );
    let first = |(field, on_disk, requested)| LearnError::Mismatch {
        path: out.join(CONFIG),
        field,
        on_disk,
        requested,
    };
    // The task first: a model is never silently turned into another task's.
    if card.task != m.task {
        return Err(first(("task".into(), card.task, m.task.clone())));
    }
    if let Some(d) = crate::first_difference(&on_disk, &asked) {
        return Err(first(d));
    }
    let path = out.join(HISTORY_CSV);
    let recorded = card
        .files
        .get(HISTORY_CSV)
        .map(String::as_str)
        .unwrap_or_default();
    let history = parse_history(&read_verified(&path, recorded)?, &path)?;
    Ok(TrainOutcome {
        card,
        history,
        run: TrainRun::AlreadyDone,
    })
}

/// A trained model loaded from its folder.
#[derive(Debug, Clone)]
pub struct TrainedModel {
    /// What `config.json` says.
    pub card: ModelCard,
    /// The network with the best weights.
    pub network: Network,
    /// The normalisers it was trained with.
    pub normalisers: Normalisers,
    /// The folder.
    pub dir: PathBuf,
    /// The SHA-256 of its `config.json` as read (which holds its files' checksums): what
    /// a dataset it drove records.
    pub config_sha256: String,
}

impl TrainedModel {
    /// Loads a model folder, checking every file.
    pub fn load(dir: &Path) -> Result<Self, LearnError> {
        let config_path = dir.join(CONFIG);
        let text = crate::files::read_text_capped(&config_path, 1 << 20)?;
        crate::check_format_version(&text, &config_path, MODEL_FORMAT_VERSION, "model")?;
        let card: ModelCard = serde_json::from_str(&text).map_err(|e| LearnError::Parse {
            source_name: config_path.display().to_string(),
            message: e.to_string(),
        })?;
        card.model.validate()?;
        let recorded = |name: &str| {
            card.files.get(name).ok_or_else(|| LearnError::Corrupt {
                path: config_path.clone(),
                reason: format!("lists no checksum for `{name}`"),
            })
        };
        let weights = dir.join(WEIGHTS);
        let bytes = read_verified(&weights, recorded(WEIGHTS)?)?;
        let normalisers_path = dir.join(NORMALISERS);
        let normalisers = Normalisers::parse(
            &read_verified(&normalisers_path, recorded(NORMALISERS)?)?,
            &normalisers_path,
            card.model.feature_dim,
            card.model.control_dim,
        )?;
        for (name, sha256) in &card.files {
            match name.as_str() {
                WEIGHTS | NORMALISERS => {}
                HISTORY_CSV => drop(read_verified(&dir.join(name), sha256)?),
                _ => {
                    return Err(LearnError::Corrupt {
                        path: config_path.clone(),
                        reason: format!("lists `{name}`, which is not a file of a model"),
                    });
                }
            }
        }
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| candle(&weights, e))?;
        for (name, tensor) in &tensors {
            let values = tensor
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(|e| candle(&weights, e))?;
            if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
                return Err(LearnError::Corrupt {
                    path: weights,
                    reason: format!("tensor `{name}` holds the non-finite weight {bad}"),
                });
            }
        }
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let network = Network::new(&card.model, vb).map_err(|e| candle(&weights, e))?;
        Ok(Self {
            card,
            network,
            normalisers,
            dir: dir.to_path_buf(),
            config_sha256: crate::files::sha256_hex(text.as_bytes()),
        })
    }

    /// Checks that the model fits a task: its name and the feature, control and
    /// horizon sizes; says what does not match.
    pub fn check_fits(
        &self,
        task: &str,
        feature_dim: usize,
        control_dim: usize,
        horizon: usize,
    ) -> Result<(), LearnError> {
        let c = &self.card.model;
        let checks = [
            ("task", self.card.task.clone(), task.to_string()),
            (
                "feature_dim",
                c.feature_dim.to_string(),
                feature_dim.to_string(),
            ),
            (
                "control_dim",
                c.control_dim.to_string(),
                control_dim.to_string(),
            ),
            ("horizon", c.horizon.to_string(), horizon.to_string()),
        ];
        for (field, model, wanted) in checks {
            if model != wanted {
                return Err(LearnError::Mismatch {
                    path: self.dir.join(CONFIG),
                    field: field.into(),
                    on_disk: model,
                    requested: wanted,
                });
            }
        }
        Ok(())
    }
}
