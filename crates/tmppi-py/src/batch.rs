//! MPPI over your own model written in Python: [`ModelPlanner`], with the model either
//! traced into programs ([`tmppi::program`]) that the planner's lane kernels run, or
//! evaluated by Python callbacks, one call per horizon step for every sample at once
//! (the engine's [`BatchMppi`]). `tmppi.MPPI` wraps it with pytorch_mppi's signature.

use std::sync::Mutex;

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use serde::Deserialize;
use tmppi::program::{Model, Op, Program, Reg};
use tmppi::{
    BatchMppi, BatchProblem, ControlBounds, Controller, Mppi, MppiConfig, PlanError, Real, Solution,
};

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

/// How a [`ModelPlanner`] evaluates the rollouts.
enum Engine {
    /// The traced programs, in the native kernels.
    Compiled(Box<Mppi<Model, Model>>),
    /// The Python callbacks.
    Callbacks(Box<BatchMppi>),
}

impl Engine {
    fn reset(&mut self, seed: u64) {
        match self {
            Engine::Compiled(m) => m.reset(seed),
            Engine::Callbacks(m) => m.reset(seed),
        }
    }
    fn solution(&self) -> &Solution {
        match self {
            Engine::Compiled(m) => m.solution(),
            Engine::Callbacks(m) => m.solution(),
        }
    }
    fn config(&self) -> &MppiConfig {
        match self {
            Engine::Compiled(m) => m.config(),
            Engine::Callbacks(m) => m.config(),
        }
    }
    fn control_dim(&self) -> usize {
        match self {
            Engine::Compiled(m) => m.bounds().dim(),
            Engine::Callbacks(m) => m.bounds().dim(),
        }
    }
    fn costs(&self) -> &[Real] {
        match self {
            Engine::Compiled(m) => m.costs(),
            Engine::Callbacks(m) => m.costs(),
        }
    }
    fn weights(&self) -> &[Real] {
        match self {
            Engine::Compiled(m) => m.weights(),
            Engine::Callbacks(m) => m.weights(),
        }
    }
    fn set_plan(&mut self, plan: &[Real]) -> Result<(), tmppi::ConfigError> {
        match self {
            Engine::Compiled(m) => m.set_plan(plan),
            Engine::Callbacks(m) => m.set_plan(plan),
        }
    }
    fn sample(&self, k: usize, out: &mut [Real]) {
        match self {
            Engine::Compiled(m) => m.sample(k, out),
            Engine::Callbacks(m) => m.sample(k, out),
        }
    }
}

/// A program as the tracer writes it (`python/tmppi/trace.py`), before validation.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TracedProgram {
    ops: Vec<Op>,
    outputs: Vec<Reg>,
}

/// A model as the tracer writes it.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TracedModel {
    dynamics: TracedProgram,
    stage: TracedProgram,
    terminal: Option<TracedProgram>,
}

impl TracedModel {
    /// The validated model, for states of `n` entries and controls within `bounds`.
    fn build(self, n: usize, bounds: ControlBounds) -> Result<Model, String> {
        let dims = (n, bounds.dim(), 0);
        let program = |p: TracedProgram, what: &str| {
            Program::new(p.ops, p.outputs, dims).map_err(|e| format!("the traced {what}: {e}"))
        };
        let dynamics = program(self.dynamics, "dynamics")?;
        let stage = program(self.stage, "running_cost")?;
        let terminal = self
            .terminal
            .map(|t| program(t, "terminal_state_cost"))
            .transpose()?;
        Model::new(dynamics, stage, terminal, bounds, Vec::new())
            .map_err(|e| format!("the traced model: {e}"))
    }
}

/// MPPI over a model of the user's: traced programs in the native kernels, or Python
/// callbacks.
#[pyclass(module = "tmppi._tmppi")]
pub struct ModelPlanner {
    inner: Mutex<Engine>,
    state_dim: usize,
}

#[pymethods]
impl ModelPlanner {
    /// The planner for states of `state_dim` entries and controls within
    /// [`lower`, `upper`], with `config` (JSON: fields of `MppiConfig` over its
    /// defaults); with `model` (JSON, the tracer's programs) it runs them natively, and
    /// without it through the callbacks each `command` is given.
    #[new]
    #[pyo3(signature = (config, state_dim, lower, upper, model=None))]
    fn new(
        config: &str,
        state_dim: usize,
        lower: Vec<Real>,
        upper: Vec<Real>,
        model: Option<&str>,
    ) -> PyResult<Self> {
        if lower.len() != upper.len() {
            return Err(error(format!(
                "{} lower bounds but {} upper bounds",
                lower.len(),
                upper.len()
            )));
        }
        let bounds = ControlBounds { lower, upper };
        let config = merged_config(MppiConfig::default(), config)?;
        let engine = match model {
            Some(text) => {
                let traced: TracedModel = serde_json::from_str(text)
                    .map_err(|e| error(format!("the traced model: {e}")))?;
                let model = traced.build(state_dim, bounds).map_err(error)?;
                let mppi = Mppi::new(config, model.clone(), model).map_err(error)?;
                Engine::Compiled(Box::new(mppi))
            }
            None => Engine::Callbacks(Box::new(
                BatchMppi::new(config, state_dim, bounds).map_err(error)?,
            )),
        };
        Ok(Self {
            inner: Mutex::new(engine),
            state_dim,
        })
    }

    /// Whether the traced programs run (else the callbacks).
    #[getter]
    fn compiled(&self) -> PyResult<bool> {
        Ok(matches!(*self.lock()?, Engine::Compiled(_)))
    }

    /// Forgets the plan and reseeds the sampling.
    fn reset(&self, seed: u64) -> PyResult<()> {
        self.lock()?.reset(seed);
        Ok(())
    }

    /// Plans from `state` (float32 bytes) and returns the control (float32 bytes): with
    /// the traced programs (the GIL released), or with `callbacks` evaluating the
    /// rollouts. An exception of a callback propagates; the plan and the step counter
    /// stay as they were.
    #[pyo3(signature = (state, callbacks=None))]
    fn command<'py>(
        &self,
        py: Python<'py>,
        state: &[u8],
        callbacks: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let state = floats(state, "state")?;
        let mut inner = self.lock()?;
        match (&mut *inner, callbacks) {
            (Engine::Compiled(mppi), _) => {
                let planned = py.detach(|| mppi.command(&state).map(<[Real]>::to_vec));
                Ok(bytes(py, &planned.map_err(error)?))
            }
            (Engine::Callbacks(mppi), Some(object)) => {
                let mut problem = Callbacks { py, object };
                match mppi.command(&state, &mut problem) {
                    Ok(u) => Ok(bytes(py, u)),
                    Err(PlanError::State(e)) => Err(error(e)),
                    Err(PlanError::Problem(e)) => Err(e),
                }
            }
            (Engine::Callbacks(_), None) => Err(error("a planner over callbacks needs them")),
        }
    }

    /// Replaces the plan (float32 bytes, H × m; clamped to the bounds).
    fn set_plan(&self, plan: &[u8]) -> PyResult<()> {
        let plan = floats(plan, "U")?;
        self.lock()?.set_plan(&plan).map_err(error)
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
        let hm = c.horizon * inner.control_dim();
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

    /// Whether the last step found a sample of finite cost (else the plan was kept).
    #[getter]
    fn planned(&self) -> PyResult<bool> {
        Ok(self.lock()?.solution().status != tmppi::Status::NoFiniteCost)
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

impl ModelPlanner {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, Engine>> {
        lock(&self.inner, "planner")
    }
}
