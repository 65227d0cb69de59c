//! The model folder: its files' names, the card `config.json` holds, the checkpoints
//! and `history.csv` written while training, and the loading of a finished model with
//! every file checked against the checksum its card records.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::features::FeatureLayout;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use tmppi_envs::program::IDENTITY;

use super::{EpochReport, TrainOutcome, TrainRun, TrainSettings, TrainState, candle};
use crate::LearnError;
use crate::dataset::{Dataset, NORMALISERS, Normalisers};
use crate::files::{cap, read_verified, sha256_hex, sha256_of_file, verify_file, write_atomic};
use crate::model::{Network, TransformerConfig};

/// Version of the model folder's format. (5: the card carries the SHA-256 of its own
/// content, [`crate::record`].)
pub const MODEL_FORMAT_VERSION: u32 = 5;
/// The best weights.
pub const WEIGHTS: &str = "model.safetensors";
/// The model's config and results.
pub const CONFIG: &str = "config.json";
/// Per-epoch losses.
pub const HISTORY_CSV: &str = "history.csv";
/// Checkpoints are named by their epoch, `checkpoint-00007.safetensors`: the training
/// state names the one it belongs to, so the two never disagree (see
/// [`WritePoint`](super::WritePoint)).
const CHECKPOINT_PREFIX: &str = "checkpoint-";
pub(super) const STATE: &str = "train_state.json";

/// The checkpoint file of `epoch`.
pub(super) fn checkpoint_file(epoch: usize) -> String {
    format!("{CHECKPOINT_PREFIX}{epoch:05}.safetensors")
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
    /// The checksums of the task's programs, for a task made of programs (its dataset's
    /// [`IDENTITY`] entry): a task of the same name with other programs is refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_programs: Option<serde_json::Value>,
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
    /// The identity of each dataset's manifest, the first one's first
    /// ([`Dataset::manifests_sha256`]): the content it was trained on, not only its
    /// folders.
    pub datasets_sha256: Vec<String>,
    /// The feature layout it reads (the dataset's).
    #[serde(default, skip_serializing_if = "FeatureLayout::is_absolute")]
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

/// Removes `path`; one already gone is fine.
pub(super) fn remove_file(path: &Path) -> Result<(), LearnError> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(LearnError::io(path, e)),
        _ => Ok(()),
    }
}

/// Removes every checkpoint file in `out` but `keep`.
pub(super) fn remove_checkpoints_except(out: &Path, keep: Option<&str>) -> Result<(), LearnError> {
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
pub(super) fn save_tensors(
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

const HISTORY_HEADER: &str = "epoch,train_loss,validation_loss,seconds";

pub(super) fn write_history(out: &Path, history: &[EpochReport]) -> Result<(), LearnError> {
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

/// Saves the current weights of `varmap` to `path`; returns their SHA-256.
pub(super) fn save_weights(varmap: &VarMap, path: &Path) -> Result<String, LearnError> {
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
pub(super) fn write_card(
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
        task_programs: m.task_config.get(IDENTITY).cloned(),
        labels: Labels::of_dataset(m.teacher.is_some()),
        model: config,
        training: settings.clone(),
        dataset: data.dir.display().to_string(),
        more_datasets: data.more.iter().map(|d| d.display().to_string()).collect(),
        datasets_sha256: data.manifests_sha256.clone(),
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
    let path = out.join(CONFIG);
    let text = crate::record::seal(&card, &path.display().to_string())?;
    write_atomic(&path, text.as_bytes())?;
    Ok(card)
}

/// A model folder that already holds a finished model (its `config.json`): verified
/// whole and reported done if it was trained as asked, else an error naming the first
/// difference. A finished model is never trained over.
pub(super) fn finished_model(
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
    // And the data, by content.
    let (mut on_disk, mut asked) = (on_disk, asked);
    on_disk["datasets_sha256"] = serde_json::json!(card.datasets_sha256);
    asked["datasets_sha256"] = serde_json::json!(data.manifests_sha256);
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
    let history = parse_history(&read_verified(&path, recorded, cap::TABLE)?, &path)?;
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
        let text = crate::files::read_text_capped(&config_path, crate::files::cap::RECORD)?;
        crate::check_format_version(&text, &config_path, MODEL_FORMAT_VERSION, "model")?;
        let card: ModelCard = crate::record::open(
            &text,
            &config_path,
            "train the model again (into a new folder)",
        )?;
        card.model.validate()?;
        let recorded = |name: &str| {
            card.files.get(name).ok_or_else(|| LearnError::Corrupt {
                path: config_path.clone(),
                reason: format!("lists no checksum for `{name}`"),
            })
        };
        let weights = dir.join(WEIGHTS);
        let bytes = read_verified(&weights, recorded(WEIGHTS)?, cap::WEIGHTS)?;
        let normalisers_path = dir.join(NORMALISERS);
        let normalisers = Normalisers::parse(
            &read_verified(&normalisers_path, recorded(NORMALISERS)?, cap::NORMALISERS)?,
            &normalisers_path,
            card.model.feature_dim,
            card.model.control_dim,
        )?;
        for (name, sha256) in &card.files {
            match name.as_str() {
                WEIGHTS | NORMALISERS => {}
                HISTORY_CSV => verify_file(&dir.join(name), sha256)?,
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

    /// Checks that the model was trained on the task `name` described by `description`
    /// ([`tmppi_envs::task::Task::describe`]): the same name, and for a task made of
    /// programs the same programs; the error names both tasks, or the programs that
    /// changed.
    pub fn check_task(
        &self,
        name: &str,
        description: &serde_json::Value,
    ) -> Result<(), LearnError> {
        let unfit = |reason: String| LearnError::Unfit {
            path: self.dir.join(CONFIG),
            reason,
        };
        if self.card.task != name {
            return Err(unfit(format!(
                "a model of the task `{}`, not of the task `{name}`: give a model trained on `{name}`",
                self.card.task
            )));
        }
        let wanted = description.get(IDENTITY);
        if self.card.task_programs.as_ref() != wanted {
            let none = serde_json::Value::Null;
            let (trained, given) = (
                self.card.task_programs.as_ref().unwrap_or(&none),
                wanted.unwrap_or(&none),
            );
            let (field, on_disk, requested) = crate::first_difference(trained, given)
                .unwrap_or_else(|| (String::new(), trained.to_string(), given.to_string()));
            let dot = if field.is_empty() { "" } else { "." };
            return Err(unfit(format!(
                "the programs of `{name}` changed since the model was trained \
                 ({IDENTITY}{dot}{field}: {on_disk} in the model, {requested} now): train \
                 it again on data of these programs"
            )));
        }
        Ok(())
    }

    /// Checks that the model fits a task: its name and the feature, control and
    /// horizon sizes; says what does not match, and that another model (or the
    /// model's own settings) is the way out: the model is an input.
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
                let reason = if field == "task" {
                    format!(
                        "a model of the task `{model}`, not of the task `{wanted}`: give a \
                         model trained on `{wanted}`"
                    )
                } else {
                    format!(
                        "the model was trained with `{field}` = {model}, but {wanted} is \
                         needed here: give a model trained with {field} {wanted}{}",
                        if field == "horizon" {
                            format!(", or plan with the model's horizon, {model}")
                        } else {
                            String::new()
                        }
                    )
                };
                return Err(LearnError::Unfit {
                    path: self.dir.join(CONFIG),
                    reason,
                });
            }
        }
        Ok(())
    }
}
