//! `tmppi.Task`: a task defined in Python, [`ProgramTask`] here, a
//! [`tmppi_envs::program::ProgramTask`] made of the programs the numpy tracer wrote
//! (`python/tmppi/trace.py`) and of the Python `reset(seed)` that gives each episode's
//! start state and parameters. The jobs (`commands.rs`) run it as any task: natively, in
//! parallel, with the GIL released; Python is called only for `reset`, once an episode,
//! under the GIL ([`PythonStarts`]).

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use tmppi::{ControlBounds, MppiConfig, Real};
use tmppi_envs::EnvError;
use tmppi_envs::program::{self, ProgramSpec, Starts};
use tmppi_envs::task::Task as _;

use crate::batch::TracedModel;
use crate::env::merged_config;
use crate::{error, floats};

/// The starts of a task defined in Python: `reset(seed)`, through the Python side's
/// checks (`tmppi.task._Starts`: the state's shape, the parameters' names and shapes
/// against reset(0)'s, finite values), giving float32 bytes of the state and of the
/// parameters; the task checks their lengths again.
struct PythonStarts {
    reset: Py<PyAny>,
}

impl Starts for PythonStarts {
    fn start(&self, seed: u64) -> Result<(Vec<Real>, Vec<Real>), EnvError> {
        let failed = |reason: String| EnvError::InvalidConfig {
            field: "reset".into(),
            reason,
        };
        Python::attach(|py| {
            let given = self.reset.call1(py, (seed,)).map_err(|e| {
                let value = e.value(py);
                let kind = value
                    .get_type()
                    .name()
                    .map_or_else(|_| "an exception".to_string(), |n| n.to_string());
                failed(if kind == "ValueError" {
                    value.to_string()
                } else {
                    format!("reset({seed}) raised {kind}: {value}")
                })
            })?;
            let (state, params): (Bound<'_, PyBytes>, Bound<'_, PyBytes>) =
                given.extract(py).map_err(|e| {
                    failed(format!(
                        "reset({seed}): the task's starts gave no (state, parameters) bytes: {e}"
                    ))
                })?;
            let convert = |b: &Bound<'_, PyBytes>, what: &str| {
                floats(b.as_bytes(), what).map_err(|e| failed(format!("reset({seed}): {e}")))
            };
            Ok((convert(&state, "state")?, convert(&params, "params")?))
        })
    }
}

/// A task made of traced programs and a Python `reset` (see the module).
#[pyclass(module = "tmppi._tmppi", frozen)]
pub struct ProgramTask {
    pub(crate) inner: program::ProgramTask,
    /// Its MPPI settings.
    mppi: MppiConfig,
}

#[pymethods]
impl ProgramTask {
    /// The task `name`: `programs` (JSON: the tracer's dynamics, stage, terminal and
    /// success programs), states of `state_dim` entries, controls within [`lower`,
    /// `upper`], the parameters' names and sizes `params` in the programs' order with
    /// reset(0)'s values `values`, a budget of `steps`, `config` (JSON: fields of
    /// `MppiConfig` over the study's defaults, `MppiConfig::default()`), the entries'
    /// names, and `starts(seed) -> (state bytes, parameter bytes)`.
    #[new]
    #[pyo3(signature = (name, programs, state_dim, lower, upper, params, values, steps, config, state_names, control_names, starts))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        name: String,
        programs: &str,
        state_dim: usize,
        lower: Vec<Real>,
        upper: Vec<Real>,
        params: Vec<(String, usize)>,
        values: Vec<Real>,
        steps: usize,
        config: &str,
        state_names: Vec<String>,
        control_names: Vec<String>,
        starts: Py<PyAny>,
    ) -> PyResult<Self> {
        if lower.len() != upper.len() {
            return Err(error(format!(
                "{} lower bounds but {} upper bounds",
                lower.len(),
                upper.len()
            )));
        }
        let m = lower.len();
        let mut traced: TracedModel = serde_json::from_str(programs)
            .map_err(|e| error(format!("the traced programs of `{name}`: {e}")))?;
        let in_task = |e: String| error(format!("{e} (the task `{name}`)"));
        let success = traced
            .success
            .take()
            .map(|t| t.build("success", (state_dim, 0, values.len())))
            .transpose()
            .map_err(in_task)?;
        let bounds = ControlBounds { lower, upper };
        let model = traced.build(state_dim, bounds, values).map_err(in_task)?;
        let base = MppiConfig {
            noise_sigma: vec![1.0; m],
            ..MppiConfig::default()
        };
        let mppi = merged_config(base, config)?;
        let inner = program::ProgramTask::from_spec(ProgramSpec {
            name,
            model,
            success,
            state_names,
            control_names,
            params,
            steps,
            mppi: mppi.clone(),
            starts: Box::new(PythonStarts { reset: starts }),
        })
        .map_err(error)?;
        Ok(Self { inner, mppi })
    }

    /// Its name.
    #[getter]
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    /// Its description (JSON), as its dataset's manifest and its model's card record
    /// it: names, bounds, parameters, budget and its programs' checksums.
    #[getter]
    fn description(&self) -> PyResult<String> {
        serde_json::to_string(&self.inner.describe()).map_err(error)
    }

    /// Its MPPI settings (JSON), every field.
    #[getter]
    fn config(&self) -> PyResult<String> {
        serde_json::to_string(&self.mppi).map_err(error)
    }
}
