//! # tmppi-learn: the learned warm start
//!
//! TransformerMPPI trains a map Π_θ from the last k = 5 feature vectors
//! [state ‖ context] of a task to the H × m mean control sequence, on the plans MPPI
//! produced on many maps, and lets it propose MPPI's mean at run time.
//!
//! The modules, in the order of the pipeline:
//! - [`collect`]: MPPI on seeded training maps, recording (history → U*) examples,
//!   in parallel, resumable;
//! - [`dataset`]: the format on disk (safetensors shards + a JSON manifest with their
//!   checksums), the reader, and the deterministic split by map;
//! - [`features`]: which feature vector of a task the model sees; [`history`]: the
//!   sliding window of feature vectors;
//! - [`normalise`]: the per-feature quantile transform to [0, 1] and its inverse,
//!   fitted on the training split ([`dataset::Normalisers`]);
//! - [`model`]: the encoder–decoder transformer (candle), [`train`]: teacher-forced
//!   training with exact resumption, [`infer`]: the batch-1 inference path with a
//!   key/value cache;
//! - [`warm_start`]: the learned warm start (the one normalise → predict → inverse →
//!   clamp pipeline, whatever network it carries) and [`warm_start::LearnedMppi`];
//! - [`method`]: the methods compared, and the one edge where a method becomes a policy
//!   ([`method::Method::policy`], a [`method::BoxedPolicy`]);
//! - [`eval`] and [`stats`]: the evaluation jobs and their statistics;
//! - [`interrupt`]: a process-wide stop request, checked per map, batch and episode;
//! - [`profile`]: the study's `quick` and `paper` settings as data; [`files`]: the
//!   atomic writer, checksums, folder markers and locks; [`record`]: the manifests and
//!   model cards that carry the checksum of their own content.
//!
//! ```
//! use tmppi_learn::history::FeatureHistory;
//!
//! let mut history = FeatureHistory::new(tmppi_learn::HISTORY, 2);
//! history.push(&[1.0, 2.0]); // the first vector fills the window
//! history.push(&[3.0, 4.0]);
//! assert_eq!(&history.window()[6..], &[1.0, 2.0, 3.0, 4.0]);
//! ```

use std::path::{Path, PathBuf};

pub mod collect;
pub mod dataset;
pub mod eval;
pub mod features;
pub mod files;
pub mod history;
pub mod infer;
pub mod interrupt;
pub mod method;
pub mod model;
pub mod normalise;
pub mod profile;
pub mod record;
pub mod stats;
pub mod train;
pub mod warm_start;

/// Length of the feature history the transformer reads (the study's k).
pub const HISTORY: usize = 5;

/// The first field where `a` and `b` differ, as (path, value in a, value in b), their
/// JSON forms compared key by key: `training.epochs`, `mppi.noise_sigma[1]`.
pub(crate) fn first_difference(
    a: &impl serde::Serialize,
    b: &impl serde::Serialize,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    fn walk(path: &str, a: &Value, b: &Value) -> Option<(String, String, String)> {
        let join = |key: &str| {
            if path.is_empty() {
                key.to_string()
            } else {
                format!("{path}.{key}")
            }
        };
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                keys.into_iter().find_map(|k| {
                    let null = Value::Null;
                    walk(
                        &join(k),
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                    )
                })
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
                .iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (p, q))| walk(&format!("{path}[{i}]"), p, q)),
            _ if a == b => None,
            _ => Some((path.to_string(), a.to_string(), b.to_string())),
        }
    }
    match (serde_json::to_value(a), serde_json::to_value(b)) {
        (Ok(a), Ok(b)) => walk("", &a, &b),
        // What cannot be compared counts as different, never as the same.
        _ => Some((
            "(settings)".into(),
            "not comparable".into(),
            "not comparable".into(),
        )),
    }
}

/// Checks the `format_version` of a JSON file before its full parse, so a file of
/// another version says so rather than naming a field that version lacks.
pub(crate) fn check_format_version(
    text: &str,
    path: &Path,
    expected: u32,
    what: &str,
) -> Result<(), LearnError> {
    let found = serde_json::from_str::<serde_json::Value>(text)
        .ok()
        .and_then(|v| v.get("format_version").and_then(serde_json::Value::as_u64));
    match found {
        Some(v) if v != u64::from(expected) => Err(LearnError::Corrupt {
            path: path.to_path_buf(),
            reason: format!(
                "{what} format version {v} but this build reads version {expected}: make it \
                 again with this build"
            ),
        }),
        _ => Ok(()),
    }
}

/// Why a learning job could not go on.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// A file could not be read or written.
    #[error("{}: {error}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said (in the message, not chained, so it prints once).
        error: std::io::Error,
    },
    /// A config or manifest does not parse.
    #[error("{source_name}: {message}")]
    Parse {
        /// The file or text at fault.
        source_name: String,
        /// What the parser said.
        message: String,
    },
    /// A setting is out of range.
    #[error("invalid `{field}`: {reason}")]
    InvalidConfig {
        /// The field at fault.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// An input (a model, a dataset) does not fit what it is used for: another folder
    /// or other arguments are the way out, never the output folder.
    #[error("{}: {reason}", .path.display())]
    Unfit {
        /// The input's file that says so.
        path: PathBuf,
        /// What does not fit, naming both sides.
        reason: String,
    },
    /// An existing output folder was made with other settings (for an input that does
    /// not fit, [`LearnError::Unfit`]).
    #[error(
        "{}: `{field}` is {on_disk} on disk but {requested} was asked for; use another output folder or the same arguments",
        .path.display()
    )]
    Mismatch {
        /// The manifest.
        path: PathBuf,
        /// The first field that differs.
        field: String,
        /// Its value on disk.
        on_disk: String,
        /// The value asked for.
        requested: String,
    },
    /// A file is damaged or inconsistent with its manifest.
    #[error("{}: {reason}", .path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// An output folder belongs to another command (or to none).
    #[error("{}: {reason}", .path.display())]
    Folder {
        /// The folder.
        path: PathBuf,
        /// Whose it is and what was asked.
        reason: String,
    },
    /// The task could not be set up.
    #[error(transparent)]
    Env(#[from] tmppi_envs::EnvError),
    /// The MPPI settings are invalid.
    #[error("invalid MPPI settings: {0}")]
    Mppi(#[from] tmppi::ConfigError),
    /// A normaliser could not be fitted, read or written.
    #[error(transparent)]
    Normalise(#[from] normalise::NormaliseError),
    /// A tensor computation failed.
    #[error("tensor computation failed: {0}")]
    Compute(String),
    /// A state the planner cannot plan from.
    #[error(transparent)]
    State(#[from] tmppi::StateError),
    /// Stopped on request ([`interrupt::request`]); a run with the same arguments
    /// resumes.
    #[error("interrupted; run it again with the same arguments to resume")]
    Interrupted,
}

impl LearnError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            error,
        }
    }
}
