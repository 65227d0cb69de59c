//! MPPI over your own model written in Python: [`CallbackPlanner`], the engine's
//! [`BatchMppi`] with the rollouts evaluated by Python callbacks, one call per horizon
//! step for every sample at once (`tmppi.MPPI` wraps it with pytorch_mppi's signature).

use std::sync::Mutex;

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use tmppi::{BatchMppi, BatchProblem, ControlBounds, MppiConfig, PlanError, Real};

use crate::env::{merged_config, solution_dict};
use crate::{bytes, error, floats, lock};

/// The Python object whose methods evaluate the rollouts: `step(t, states, controls)`
/// and `stage_costs(t, states, controls)` return float32 bytes (K × n, K),
/// `terminal_costs(states)` bytes (K) or None. It checks what the user's functions
/// return and names them in its errors.
struct Callbacks<'a, 'py> {
    py: Python<'py>,
    object: &'a Bound<'py, PyAny>,
}

impl<'py> Callbacks<'_, 'py> {
    /// Calls `method` and copies the float32 bytes it returns into `out` (false if it
    /// returned None).
    fn call<A: pyo3::call::PyCallArgs<'py>>(
        &self,
        method: &str,
        args: A,
        out: &mut [Real],
    ) -> PyResult<bool> {
        let result = self.object.call_method1(method, args)?;
        if result.is_none() {
            return Ok(false);
        }
        let raw = result.cast::<PyBytes>()?.as_bytes();
        let values = floats(raw, method)?;
        if values.len() != out.len() {
            return Err(error(format!(
                "{method} gave {} values where {} were expected",
                values.len(),
                out.len()
            )));
        }
        out.copy_from_slice(&values);
        Ok(true)
    }
}

impl BatchProblem for Callbacks<'_, '_> {
    type Error = PyErr;

    fn step(&mut self, t: usize, x: &[Real], u: &[Real], next: &mut [Real]) -> PyResult<()> {
        let args = (t, bytes(self.py, x), bytes(self.py, u));
        self.call("step", args, next).map(|_| ())
    }

    fn stage_costs(
        &mut self,
        t: usize,
        x: &[Real],
        u: &[Real],
        costs: &mut [Real],
    ) -> PyResult<()> {
        let args = (t, bytes(self.py, x), bytes(self.py, u));
        self.call("stage_costs", args, costs).map(|_| ())
    }

    fn terminal_costs(&mut self, x: &[Real], costs: &mut [Real]) -> PyResult<bool> {
        self.call("terminal_costs", (bytes(self.py, x),), costs)
    }
}

/// MPPI whose rollouts Python callbacks evaluate.
#[pyclass(module = "tmppi._tmppi")]
pub struct CallbackPlanner {
    inner: Mutex<BatchMppi>,
    state_dim: usize,
}

#[pymethods]
impl CallbackPlanner {
    /// The planner for states of `state_dim` entries and controls within
    /// [`lower`, `upper`], with `config` (JSON: fields of `MppiConfig` over its
    /// defaults).
    #[new]
    fn new(config: &str, state_dim: usize, lower: Vec<Real>, upper: Vec<Real>) -> PyResult<Self> {
        if lower.len() != upper.len() {
            return Err(error(format!(
                "{} lower bounds but {} upper bounds",
                lower.len(),
                upper.len()
            )));
        }
        let bounds = ControlBounds { lower, upper };
        let config = merged_config(MppiConfig::default(), config)?;
        let inner = BatchMppi::new(config, state_dim, bounds).map_err(error)?;
        Ok(Self {
            inner: Mutex::new(inner),
            state_dim,
        })
    }

    /// Forgets the plan and reseeds the sampling.
    fn reset(&self, seed: u64) -> PyResult<()> {
        self.lock()?.reset(seed);
        Ok(())
    }

    /// Plans from `state` (float32 bytes) with `callbacks` evaluating the rollouts and
    /// returns the control (float32 bytes). An exception of a callback propagates; the
    /// plan and the step counter stay as they were.
    fn command<'py>(
        &self,
        py: Python<'py>,
        state: &[u8],
        callbacks: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let state = floats(state, "state")?;
        let mut inner = self.lock()?;
        let mut problem = Callbacks {
            py,
            object: callbacks,
        };
        match inner.command(&state, &mut problem) {
            Ok(u) => Ok(bytes(py, u)),
            Err(PlanError::State(e)) => Err(error(e)),
            Err(PlanError::Problem(e)) => Err(e),
        }
    }

    /// The plan (float32 bytes, H × m).
    fn plan<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(bytes(py, &self.lock()?.solution().plan))
    }

    /// The last iteration's sample costs (float32 bytes, K).
    fn costs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(bytes(py, self.lock()?.costs()))
    }

    /// The last iteration's sample weights (float32 bytes, K).
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(bytes(py, self.lock()?.weights()))
    }

    /// The last iteration's clamped samples (float32 bytes, K × H × m).
    fn samples<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let inner = self.lock()?;
        let c = inner.config();
        let hm = c.horizon * inner.bounds().dim();
        let mut all = vec![0.0; c.samples * hm];
        for (k, out) in all.chunks_exact_mut(hm).enumerate() {
            inner.sample(k, out);
        }
        Ok(bytes(py, &all))
    }

    /// The last planning step (as `Planner.solution`; nothing collides).
    fn solution<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        solution_dict(py, self.lock()?.solution())
    }

    /// The settings (JSON).
    #[getter]
    fn config(&self) -> PyResult<String> {
        serde_json::to_string(self.lock()?.config()).map_err(error)
    }

    /// n.
    #[getter]
    fn state_dim(&self) -> usize {
        self.state_dim
    }
}

impl CallbackPlanner {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, BatchMppi>> {
        lock(&self.inner, "planner")
    }
}
