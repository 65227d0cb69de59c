//! Teacher-forced training with the Huber loss (δ = 1), Adam, early stopping on the
//! validation loss, best weights kept, and resumption from the last checkpoint.
//!
//! The model folder holds `model.safetensors` (the best weights), `config.json` (sizes,
//! task, training settings, results), `normaliser.json`, `history.csv`, and while
//! training `checkpoint.safetensors` + `train_state.json` (weights, Adam moments and
//! the loop's state after the last finished epoch).

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use tmppi::noise::Stream;

use crate::LearnError;
use crate::dataset::{Dataset, Normalisers, VALIDATION_SHARE};
use crate::files::{FolderKind, cap, claim_folder, read_verified, write_json};
use crate::model::{Architecture, Network, TransformerConfig, huber_loss};

mod adam;
mod model_dir;

use adam::Adam;
pub use model_dir::{
    CONFIG, HISTORY_CSV, Labels, MODEL_FORMAT_VERSION, ModelCard, TrainedModel, WEIGHTS,
};
use model_dir::{
    STATE, checkpoint_file, finished_model, remove_checkpoints_except, remove_file, save_tensors,
    save_weights, write_card, write_history,
};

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
        // The model's sizes, checked with the settings (a profile's, when it is read):
        // the dataset's dimensions come later, and any of at least 1 fits them.
        self.model(1, 1, 1, 1).validate().map_err(|e| match e {
            LearnError::InvalidConfig { field, reason } => LearnError::InvalidConfig {
                field: field.replacen("model.", "train.", 1),
                reason,
            },
            e => e,
        })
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
    /// The datasets' identities ([`Dataset::manifests_sha256`]): a killed training
    /// resumes only on the same data.
    datasets_sha256: Vec<String>,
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

/// Mean loss over `split` in evaluation mode, in batches; a stop request
/// ([`crate::interrupt`]) is answered before every batch and, decoding autoregressively,
/// before every decoding step (a batch of 512 decoded step by step takes seconds).
fn evaluate(
    model: &Network,
    split: &Split,
    batch: usize,
    delta: f32,
    decoding: Decoding,
) -> Result<f64, LearnError> {
    let n = split.src.dim(0).map_err(compute)?;
    let mut total = 0.0;
    for start in (0..n).step_by(batch) {
        crate::interrupt::check()?;
        let len = batch.min(n - start);
        let loss = || -> candle_core::Result<Option<f64>> {
            let src = split.src.narrow(0, start, len)?;
            let tgt = split.tgt.narrow(0, start, len)?;
            let out = match decoding {
                Decoding::TeacherForced => model.forward(&src, &tgt, &mut None)?,
                Decoding::Autoregressive => {
                    match model.predict_unless(&src, &crate::interrupt::requested)? {
                        Some(out) => out,
                        None => return Ok(None),
                    }
                }
            };
            Ok(Some(
                huber_loss(&out, &tgt, delta)?.to_scalar::<f32>()? as f64
            ))
        };
        match loss().map_err(compute)? {
            Some(loss) => total += loss * len as f64,
            None => return Err(LearnError::Interrupted),
        }
    }
    Ok(total / n.max(1) as f64)
}

/// Validation loss of predicting, for every output element, its training mean.
fn mean_baseline(train: &Split, validation: &Split, delta: f32) -> candle_core::Result<f64> {
    let mean = train.tgt.mean_keepdim(0)?;
    let prediction = mean.broadcast_as(validation.tgt.shape())?.contiguous()?;
    Ok(huber_loss(&prediction, &validation.tgt, delta)?.to_scalar::<f32>()? as f64)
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
    datasets: &[String],
    adam: &mut Adam,
) -> Result<Option<TrainState>, LearnError> {
    if !state_path.exists() {
        return Ok(None);
    }
    let text = crate::files::read_text_capped(state_path, cap::RECORD)?;
    let old: TrainState = serde_json::from_str(&text).map_err(|e| LearnError::Parse {
        source_name: state_path.display().to_string(),
        message: e.to_string(),
    })?;
    let made = |m: &TransformerConfig, t: &TrainSettings, e: [usize; 2], d: &[String]| serde_json::json!({ "model": m, "training": t, "dataset_examples": e, "datasets_sha256": d });
    if let Some((field, on_disk, requested)) = crate::first_difference(
        &made(
            &old.model,
            &old.training,
            old.dataset_examples,
            &old.datasets_sha256,
        ),
        &made(config, settings, examples, datasets),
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
        let bytes = read_verified(&checkpoint, sha256, cap::WEIGHTS)?;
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

/// An error if this process is a fork of one that trained: candle's thread pools, started
/// by the first training, have no threads in a forked child, and its tensor operations
/// would wait on them forever. A child of a process that never trained trains as usual.
fn check_not_forked_after_training() -> Result<(), LearnError> {
    use std::sync::atomic::{AtomicU32, Ordering};
    /// The process that trained first (0: none yet).
    static TRAINED_IN: AtomicU32 = AtomicU32::new(0);
    let me = std::process::id();
    match TRAINED_IN.compare_exchange(0, me, Ordering::Relaxed, Ordering::Relaxed) {
        Err(parent) if parent != me => Err(LearnError::InvalidConfig {
            field: "process".into(),
            reason: format!(
                "this process is a fork of process {parent}, which trained a model: the tensor \
                 library's thread pools do not survive a fork, so training here would never \
                 finish; train in a fresh process (Python: multiprocessing's `spawn` start \
                 method), or fork before the first training"
            ),
        }),
        _ => Ok(()),
    }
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

/// [`train`], calling `after_write(epoch, point)` after each write of an epoch's write
/// sequence: the tests kill a run there and check that it resumes exactly.
pub fn train_with_hook(
    data: &Dataset,
    settings: &TrainSettings,
    out: &Path,
    progress: &mut dyn FnMut(TrainEvent),
    after_write: &mut dyn FnMut(usize, WritePoint),
) -> Result<TrainOutcome, LearnError> {
    check_not_forked_after_training()?;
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
    let mut training = Training::start(
        data,
        settings,
        out,
        config,
        (&train_rows, &validation_rows),
        examples,
    )?;

    let mut rng = Stream::new(training.state.rng);
    let n = train_rows.len();
    while !training.state.finished {
        let report = training.run_epoch(n, &mut rng, progress)?;
        training.save_epoch(&report, &mut rng, after_write)?;
        progress(TrainEvent::Epoch(&report));
    }
    training.finish()
}

/// A training run under way: the normalised splits, the model and its optimiser, and
/// the loop's state.
struct Training<'a> {
    data: &'a Dataset,
    settings: &'a TrainSettings,
    out: &'a Path,
    config: TransformerConfig,
    normalisers: Normalisers,
    train_split: Split,
    validation_split: Split,
    /// The mean baseline's validation loss ([`mean_baseline`]).
    baseline: f64,
    varmap: VarMap,
    model: Network,
    adam: Adam,
    state: TrainState,
    state_path: PathBuf,
    run: TrainRun,
}

impl<'a> Training<'a> {
    /// Normalises the splits, builds the model with its seeded weights, and takes up the
    /// state of an interrupted run in `out` (Adam and the weights restored from its
    /// checkpoint) if there is one.
    fn start(
        data: &'a Dataset,
        settings: &'a TrainSettings,
        out: &'a Path,
        config: TransformerConfig,
        (train_rows, validation_rows): (&[usize], &[usize]),
        examples: [usize; 2],
    ) -> Result<Self, LearnError> {
        let normalisers = data.normalisers.clone();
        let train_split = normalised_split(data, train_rows, &normalisers).map_err(compute)?;
        let validation_split =
            normalised_split(data, validation_rows, &normalisers).map_err(compute)?;
        let baseline = mean_baseline(&train_split, &validation_split, settings.huber_delta)
            .map_err(compute)?;

        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = Network::new(&config, vb).map_err(compute)?;
        initialise(&varmap, settings.seed).map_err(compute)?;
        let mut adam = Adam::new(&varmap, settings.learning_rate).map_err(compute)?;

        let mut state = TrainState {
            model: config.clone(),
            training: settings.clone(),
            dataset_examples: examples,
            datasets_sha256: data.manifests_sha256.clone(),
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
        let run = match load_state(
            &state_path,
            out,
            &config,
            settings,
            examples,
            &data.manifests_sha256,
            &mut adam,
        )? {
            Some(old) => {
                state = old;
                TrainRun::Resumed
            }
            None => TrainRun::Fresh,
        };
        // A run killed between writing a checkpoint and the state that names it leaves a
        // checkpoint no state names: removed (the epoch runs again and rewrites it).
        remove_checkpoints_except(out, state.checkpoint.as_ref().map(|c| c.0.as_str()))?;
        Ok(Self {
            data,
            settings,
            out,
            config,
            normalisers,
            train_split,
            validation_split,
            baseline,
            varmap,
            model,
            adam,
            state,
            state_path,
            run,
        })
    }

    /// The next epoch's training pass over the `n` training examples, in an order drawn
    /// from `rng` and with dropout drawn from a stream seeded by its next draw, then its
    /// validation loss; a diverged loss is an error.
    fn run_epoch(
        &mut self,
        n: usize,
        rng: &mut Stream,
        progress: &mut dyn FnMut(TrainEvent),
    ) -> Result<EpochReport, LearnError> {
        let settings = self.settings;
        let epoch = self.state.history.len() + 1;
        let started = Instant::now();
        let order = shuffled(n, rng);
        let mut dropout_rng = Some(Stream::new(rng.next_u64()));
        let train_loss = train_pass(
            &self.model,
            &mut self.adam,
            &self.train_split,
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
            &self.model,
            &self.validation_split,
            512,
            settings.huber_delta,
            Decoding::TeacherForced,
        )?;
        if !(train_loss.is_finite() && validation_loss.is_finite()) {
            return Err(LearnError::InvalidConfig {
                field: "train.learning_rate".into(),
                reason: format!(
                    "training diverged at epoch {epoch} (training loss {train_loss}, validation \
                     loss {validation_loss}); try a smaller learning rate"
                ),
            });
        }
        Ok(EpochReport {
            epoch,
            train_loss,
            validation_loss,
            seconds: started.elapsed().as_secs_f64(),
        })
    }

    /// The writes that end the epoch of `report`, in [`WritePoint`] order, with
    /// `after_write` after each; the state records the next draw of `rng`, from which
    /// `rng` starts again.
    fn save_epoch(
        &mut self,
        report: &EpochReport,
        rng: &mut Stream,
        after_write: &mut dyn FnMut(usize, WritePoint),
    ) -> Result<(), LearnError> {
        let (settings, out, state) = (self.settings, self.out, &mut self.state);
        let epoch = report.epoch;
        if report.validation_loss < state.best_validation_loss {
            state.best_validation_loss = report.validation_loss;
            state.best_epoch = epoch;
            state.best_weights = Some(save_weights(&self.varmap, &out.join(WEIGHTS))?);
            after_write(epoch, WritePoint::BestWeights);
        }
        state.history.push(*report);
        state.finished = epoch >= settings.epochs || epoch - state.best_epoch >= settings.patience;
        state.adam_step = self.adam.step;
        state.rng = rng.next_u64();
        *rng = Stream::new(state.rng);
        let file = checkpoint_file(epoch);
        let sha256 = save_tensors(&self.adam.tensors(), &out.join(&file))?;
        after_write(epoch, WritePoint::Checkpoint);
        let previous = state.checkpoint.replace((file, sha256));
        write_json(&self.state_path, &*state)?;
        after_write(epoch, WritePoint::State);
        if let Some((old, _)) = previous {
            remove_file(&out.join(old))?;
        }
        after_write(epoch, WritePoint::OldCheckpointRemoved);
        write_history(out, &state.history)?;
        after_write(epoch, WritePoint::History);
        Ok(())
    }

    /// The kept weights (as written, checked against their checksum) decoding as at run
    /// time, and the model's card written: the run's outcome.
    fn finish(self) -> Result<TrainOutcome, LearnError> {
        let weights = self.out.join(WEIGHTS);
        let recorded = self.state.best_weights.as_deref().unwrap_or_default();
        let tensors = candle_core::safetensors::load_buffer(
            &read_verified(&weights, recorded, cap::WEIGHTS)?,
            &Device::Cpu,
        )
        .map_err(|e| candle(&weights, e))?;
        for (name, var) in self.varmap.data().lock().expect("the var map lock").iter() {
            let tensor = tensors.get(name).ok_or_else(|| LearnError::Corrupt {
                path: weights.clone(),
                reason: format!("holds no tensor `{name}`"),
            })?;
            var.set(tensor).map_err(|e| candle(&weights, e))?;
        }
        let autoregressive = evaluate(
            &self.model,
            &self.validation_split,
            512,
            self.settings.huber_delta,
            Decoding::Autoregressive,
        )?;
        // The last check before the card: once it is written the model is finished.
        crate::interrupt::check()?;
        let card = write_card(
            self.data,
            self.settings,
            self.config,
            &self.state,
            [self.baseline, autoregressive],
            &self.normalisers,
            self.out,
        )?;
        Ok(TrainOutcome {
            card,
            history: self.state.history,
            run: self.run,
        })
    }
}
