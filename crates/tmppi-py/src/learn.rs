//! Datasets and trained models: [`Dataset`] (a finished `tmppi collect` folder, every
//! file checked against its checksum) and [`Model`] (a `tmppi train` folder, and the
//! proposal pipeline the planner runs).

use std::path::PathBuf;
use std::sync::Mutex;

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use tmppi::{ControlBounds, Dynamics, Real};
use tmppi_envs::episode::Env as _;
use tmppi_envs::registry::TaskKind;
use tmppi_envs::task::{Task, TaskOptions, TaskVisitor};
use tmppi_learn::dataset::Manifest;
use tmppi_learn::train::TrainedModel;
use tmppi_learn::warm_start::{LearnedWarmStart, Proposal};

use crate::{bytes, error, floats};

/// A finished dataset of `tmppi collect`.
#[pyclass(module = "tmppi._tmppi", frozen)]
pub struct Dataset {
    inner: tmppi_learn::dataset::Dataset,
}

#[pymethods]
impl Dataset {
    /// Opens a complete dataset folder: the manifest, every shard and the normalisers,
    /// each checked against its checksum.
    #[staticmethod]
    fn open(py: Python<'_>, dir: PathBuf) -> PyResult<Self> {
        let inner = py
            .detach(|| tmppi_learn::dataset::Dataset::open(&dir))
            .map_err(error)?;
        Ok(Self { inner })
    }

    /// The feature windows (float32 bytes, N × k × F).
    fn features<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        bytes(py, &self.inner.examples.features)
    }

    /// The plans (float32 bytes, N × H × m).
    fn plans<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        bytes(py, &self.inner.examples.plans)
    }

    /// Each example's map seed.
    #[getter]
    fn map_seed(&self) -> Vec<i64> {
        self.inner.examples.map_seed.clone()
    }

    /// Each example's control step.
    #[getter]
    fn step(&self) -> Vec<i64> {
        self.inner.examples.step.clone()
    }

    /// The manifest (JSON).
    #[getter]
    fn manifest(&self) -> PyResult<String> {
        serde_json::to_string(&self.inner.manifest).map_err(error)
    }

    /// (N, k, F, H, m).
    #[getter]
    fn shape(&self) -> (usize, usize, usize, usize, usize) {
        let m = &self.inner.manifest;
        let n = self.inner.examples.len();
        (n, m.history, m.feature_dim, m.horizon, m.control_dim)
    }

    /// The training and validation examples' indices, split by map as `tmppi train`
    /// splits them.
    fn split(&self, validation: f64) -> PyResult<(Vec<usize>, Vec<usize>)> {
        if !(0.0..1.0).contains(&validation) {
            return Err(error(format!(
                "validation share {validation} is not in [0, 1)"
            )));
        }
        Ok(self.inner.split(validation))
    }
}

/// The control bounds of a model's task: a registered task's, or those the manifest of
/// the dataset it was trained on records (a task made of programs, which only its
/// maker can build again).
fn bounds_of(trained: &TrainedModel) -> Result<ControlBounds, String> {
    let task = &trained.card.task;
    if let Ok(kind) = task.parse::<TaskKind>() {
        return kind
            .visit(&TaskOptions::default(), Bounds)
            .map_err(|e| e.to_string())?;
    }
    let recorded = Manifest::load(std::path::Path::new(&trained.card.dataset))
        .ok()
        .and_then(|m| {
            let [lower, upper] = m.task_config.get("control_bounds")?.as_array()?.as_slice() else {
                return None;
            };
            // JSON has no infinity: an unbounded side is written as null.
            let side = |v: &serde_json::Value, fill: Real| -> Option<Vec<Real>> {
                v.as_array()?
                    .iter()
                    .map(|b| {
                        if b.is_null() {
                            Some(fill)
                        } else {
                            b.as_f64().map(|b| b as Real)
                        }
                    })
                    .collect()
            };
            Some(ControlBounds {
                lower: side(lower, Real::NEG_INFINITY)?,
                upper: side(upper, Real::INFINITY)?,
            })
        });
    recorded.ok_or_else(|| {
        format!(
            "the model is of the task `{task}`, not a registered one, and its dataset {} is \
             gone: load it with its task, tmppi.Model.load(dir, task=...)",
            trained.card.dataset
        )
    })
}

/// A trained model of `tmppi train`, with the proposal pipeline of the planner.
#[pyclass(module = "tmppi._tmppi")]
pub struct Model {
    trained: TrainedModel,
    /// The pipeline of [`LearnedWarmStart::plan_for`] (it keeps buffers).
    pipeline: Mutex<LearnedWarmStart>,
}

impl Model {
    /// The trained model, for a planner.
    pub(crate) fn trained(&self) -> &TrainedModel {
        &self.trained
    }
}

/// The control bounds of a task's episodes.
struct Bounds;

impl TaskVisitor for Bounds {
    type Output = Result<ControlBounds, String>;
    fn visit<T: Task>(self, task: T) -> Self::Output {
        let env = task.episode(0, 0).map_err(|e| e.to_string())?;
        Ok(env.dynamics().control_bounds())
    }
}

#[pymethods]
impl Model {
    /// Loads a model folder, checking every file against the checksums of its card. Its
    /// predictions are clamped to its task's control bounds: `bounds` (lower, upper) when
    /// given, a registered task's, or for a task defined in Python (`tmppi.Task`) those
    /// its dataset's manifest records.
    #[staticmethod]
    #[pyo3(signature = (dir, bounds=None))]
    fn load(
        py: Python<'_>,
        dir: PathBuf,
        bounds: Option<(Vec<Real>, Vec<Real>)>,
    ) -> PyResult<Self> {
        let (trained, pipeline) = py
            .detach(|| -> Result<_, String> {
                let trained = TrainedModel::load(&dir).map_err(|e| e.to_string())?;
                let bounds = match bounds {
                    Some((lower, upper)) => ControlBounds { lower, upper },
                    None => bounds_of(&trained)?,
                };
                let pipeline = LearnedWarmStart::new(&trained, bounds, Proposal::Replace)
                    .map_err(|e| e.to_string())?;
                Ok((trained, pipeline))
            })
            .map_err(error)?;
        Ok(Self {
            trained,
            pipeline: Mutex::new(pipeline),
        })
    }

    /// The plan (float32 bytes, H × m) for a window of k feature vectors (float32 bytes,
    /// k × F, oldest first): normalise → predict → inverse-normalise → clamp, as the
    /// planner proposes.
    fn predict<'py>(&self, py: Python<'py>, window: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let window = floats(window, "window")?;
        let c = &self.trained.card.model;
        let expected = c.history * c.feature_dim;
        if window.len() != expected {
            return Err(error(format!(
                "the window has {} values but the model takes {} × {} = {expected}",
                window.len(),
                c.history,
                c.feature_dim
            )));
        }
        if let Some(i) = window.iter().position(|v| !v.is_finite()) {
            return Err(error(format!(
                "window value {i} (step {}, feature {}) is {}",
                i / c.feature_dim,
                i % c.feature_dim,
                window[i]
            )));
        }
        let mut guard = crate::lock(&self.pipeline, "model")?;
        let pipeline: &mut LearnedWarmStart = &mut guard;
        let plan = py.detach(|| pipeline.plan_for(&window).to_vec());
        Ok(bytes(py, &plan))
    }

    /// The model card (`config.json`, JSON).
    #[getter]
    fn card(&self) -> PyResult<String> {
        serde_json::to_string(&self.trained.card).map_err(error)
    }

    /// (k, F, H, m): history, features, horizon and controls.
    #[getter]
    fn shape(&self) -> (usize, usize, usize, usize) {
        let c = &self.trained.card.model;
        (c.history, c.feature_dim, c.horizon, c.control_dim)
    }

    /// The labels it was trained on: `study` or `teacher`.
    #[getter]
    fn labels(&self) -> PyResult<String> {
        let v = serde_json::to_value(self.trained.card.labels).map_err(error)?;
        Ok(v.as_str().unwrap_or_default().to_string())
    }

    /// The feature layout it sees: `study` or `robot-frame`.
    #[getter]
    fn features(&self) -> PyResult<String> {
        let v = serde_json::to_value(self.trained.card.features).map_err(error)?;
        Ok(v.as_str().unwrap_or_default().to_string())
    }

    /// The task it was trained for.
    #[getter]
    fn task(&self) -> &str {
        &self.trained.card.task
    }

    /// The folder.
    #[getter]
    fn dir(&self) -> PathBuf {
        self.trained.dir.clone()
    }
}
