//! MPPI over your own model written in Python: [`ModelPlanner`], with the model either
//! traced into programs ([`tmppi::program`]) that the planner's lane kernels run, or
//! evaluated by Python callbacks, one call per horizon step for every sample at once
//! (the engine's [`BatchMppi`]). `tmppi.MPPI` wraps it with pytorch_mppi's signature.
//! Both take plans the caller proposes per command as candidates ([`Hook`]), and
//! commands that refine the plan without shifting it.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use serde::Deserialize;
use tmppi::program::{Model, Op, Program, Reg};
use tmppi::{
    BatchMppi, BatchProblem, ControlBounds, Controller, Dynamics, MAX_CANDIDATES, Mppi, MppiConfig,
    PlanError, Real, Solution, WarmStart,
};

use tmppi_envs::program::model_checksums;
use tmppi_learn::train::TrainedModel;
use tmppi_learn::warm_start::{LearnedWarmStart, Proposal};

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

/// What the next command's warm start does, set by [`ModelPlanner::command`].
#[derive(Default)]
struct Next {
    /// Refine the plan as it is (pytorch_mppi's `shift_nominal_trajectory=False`).
    keep: bool,
    /// The caller's candidates, whole plans (H × m each), at most [`MAX_CANDIDATES`]
    /// with the learned warm start's.
    candidates: Vec<Real>,
    /// The learned warm start's features of this instant: [state ‖ parameters].
    features: Vec<Real>,
}

/// The planner's warm start (the config's, `shift` with `u_init` for `tmppi.MPPI`), or
/// the plan as it is when the command says so, with the caller's candidates offered
/// beside it: the engine's candidate rule scores them and the mean without noise and
/// samples around the cheapest. A command without candidates plans as the warm start
/// alone would.
struct Hook {
    inner: Box<dyn WarmStart>,
    /// A trained model's warm start, in place of `inner` (`tmppi.MPPI(model=...)`): it
    /// sees [state ‖ parameters] each command, and proposes as its [`Proposal`] says.
    learned: Option<LearnedWarmStart>,
    next: Arc<Mutex<Next>>,
    candidates: Vec<Real>,
}

impl WarmStart for Hook {
    fn propose(&mut self, state: &[Real], previous: &[Real], m: usize, mean: &mut [Real]) {
        // Only `ModelPlanner::command` holds it, before the step.
        let next = self.next.lock().unwrap_or_else(|e| e.into_inner());
        self.candidates.clear();
        let warm_start: &mut dyn WarmStart = match &mut self.learned {
            Some(learned) => {
                learned.observe(&next.features);
                learned
            }
            None => &mut *self.inner,
        };
        if next.keep {
            mean.copy_from_slice(previous);
        } else {
            warm_start.propose(state, previous, m, mean);
            self.candidates.extend_from_slice(warm_start.candidates());
        }
        self.candidates.extend_from_slice(&next.candidates);
    }
    fn reset(&mut self) {
        self.inner.reset();
        if let Some(learned) = &mut self.learned {
            learned.reset();
        }
    }
    fn max_candidates(&self) -> usize {
        MAX_CANDIDATES
    }
    fn candidates(&self) -> &[Real] {
        &self.candidates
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
    fn mean(&self) -> &[Real] {
        match self {
            Engine::Compiled(m) => m.mean(),
            Engine::Callbacks(m) => m.mean(),
        }
    }
}

/// A program as the tracer writes it (`python/tmppi/trace.py`), before validation.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TracedProgram {
    ops: Vec<Op>,
    outputs: Vec<Reg>,
}

impl TracedProgram {
    /// The validated program `what`, for inputs of dimensions `(n, m, parameters)`.
    pub(crate) fn build(self, what: &str, dims: (usize, usize, usize)) -> Result<Program, String> {
        Program::new(self.ops, self.outputs, dims).map_err(|e| format!("the traced {what}: {e}"))
    }
}

/// A model as the tracer writes it, and a task's success test (`tmppi.Task`'s, over
/// the state and the parameters).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TracedModel {
    dynamics: TracedProgram,
    stage: TracedProgram,
    terminal: Option<TracedProgram>,
    pub(crate) success: Option<TracedProgram>,
}

impl TracedModel {
    /// The validated model, for states of `n` entries, controls within `bounds` and
    /// these parameters (their values now; `Op::Param(i)` reads entry i); the success
    /// test is not read.
    pub(crate) fn build(
        self,
        n: usize,
        bounds: ControlBounds,
        params: Vec<Real>,
    ) -> Result<Model, String> {
        let dims = (n, bounds.dim(), params.len());
        let dynamics = self.dynamics.build("dynamics", dims)?;
        let stage = self.stage.build("running_cost", dims)?;
        let terminal = self
            .terminal
            .map(|t| t.build("terminal_state_cost", dims))
            .transpose()?;
        Model::new(dynamics, stage, terminal, bounds, params)
            .map_err(|e| format!("the traced model: {e}"))
    }
}

/// MPPI over a model of the user's: traced programs in the native kernels, or Python
/// callbacks.
#[pyclass(module = "tmppi._tmppi")]
pub struct ModelPlanner {
    inner: Mutex<Engine>,
    /// The next command's warm start settings, shared with the engine's [`Hook`].
    next: Arc<Mutex<Next>>,
    state_dim: usize,
    /// The traced model's parameter count (0 on the callbacks, which get their values
    /// from Python).
    params: usize,
    /// Whether a learned warm start proposes the plans.
    learned: bool,
    /// The plans it offers beside the mean, which the caller's leave room for.
    learned_candidates: usize,
}

#[pymethods]
impl ModelPlanner {
    /// The planner for states of `state_dim` entries and controls within
    /// [`lower`, `upper`], with `config` (JSON: fields of `MppiConfig` over its
    /// defaults); with `model` (JSON, the tracer's programs) it runs them natively, its
    /// parameters `params` (`Op::Param(i)` reads entry i), and without it through the
    /// callbacks each `command` is given. With `learned`, a model folder of
    /// `tmppi.train` on a task of these programs (`tmppi.Task`), its plan enters as
    /// `proposal` says ("candidate" beside the plan and the plan shifted, or "replace"
    /// as the mean), from the features [state ‖ parameters] of each command.
    #[new]
    #[pyo3(signature = (config, state_dim, lower, upper, model=None, params=Vec::new(), learned=None, proposal="candidate"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        config: &str,
        state_dim: usize,
        lower: Vec<Real>,
        upper: Vec<Real>,
        model: Option<&str>,
        params: Vec<Real>,
        learned: Option<PathBuf>,
        proposal: &str,
    ) -> PyResult<Self> {
        if lower.len() != upper.len() {
            return Err(error(format!(
                "{} lower bounds but {} upper bounds",
                lower.len(),
                upper.len()
            )));
        }
        if let Some(i) = params.iter().position(|p| !p.is_finite()) {
            return Err(error(format!(
                "parameter {i} is {}: it must be finite",
                params[i]
            )));
        }
        let bounds = ControlBounds { lower, upper };
        let config = merged_config(MppiConfig::default(), config)?;
        let next = Arc::new(Mutex::new(Next::default()));
        let mut hook = Hook {
            inner: config.warm_start.build(&config.u_init),
            learned: None,
            next: Arc::clone(&next),
            candidates: Vec::new(),
        };
        let count = params.len();
        let learned_candidates = learned.as_ref().map(|_| match proposal {
            "candidate" => 2,
            _ => 0,
        });
        let (engine, params) = match model {
            Some(text) => {
                let traced: TracedModel = serde_json::from_str(text)
                    .map_err(|e| error(format!("the traced model: {e}")))?;
                let model = traced.build(state_dim, bounds, params).map_err(error)?;
                if let Some(dir) = &learned {
                    hook.learned = Some(learned_warm_start(dir, proposal, &model, config.horizon)?);
                }
                let mppi = Mppi::new(config, model.clone(), model).map_err(error)?;
                let hook: Box<dyn WarmStart> = Box::new(hook);
                (
                    Engine::Compiled(Box::new(mppi.with_warm_start(hook))),
                    count,
                )
            }
            None if learned.is_some() => {
                return Err(error(
                    "model: a learned warm start needs the traced model (the callbacks' \
                     parameters live in Python)",
                ));
            }
            None => {
                let mppi = BatchMppi::new(config, state_dim, bounds).map_err(error)?;
                (Engine::Callbacks(Box::new(mppi.with_warm_start(hook))), 0)
            }
        };
        Ok(Self {
            inner: Mutex::new(engine),
            next,
            state_dim,
            params,
            learned: learned_candidates.is_some(),
            learned_candidates: learned_candidates.unwrap_or(0),
        })
    }

    /// Sets the traced model's parameters (float32 bytes, as many as it was made with;
    /// finite), from the next command on. A planner over callbacks has none here.
    fn set_params(&self, values: &[u8]) -> PyResult<()> {
        let values = floats(values, "params")?;
        if values.len() != self.params {
            return Err(error(format!(
                "{} parameter values where the traced model has {}",
                values.len(),
                self.params
            )));
        }
        if let Some(i) = values.iter().position(|p| !p.is_finite()) {
            return Err(error(format!(
                "parameter {i} is {}: it must be finite",
                values[i]
            )));
        }
        if let Engine::Compiled(mppi) = &mut *self.lock()? {
            mppi.dynamics_mut().params_mut().copy_from_slice(&values);
            mppi.cost_mut().params_mut().copy_from_slice(&values);
        }
        Ok(())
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
    /// rollouts. `candidates` (float32 bytes, whole plans of H × m, at most
    /// `MAX_CANDIDATES`) are offered beside the mean under the engine's candidate rule;
    /// `shift=False` refines the plan as it is instead of shifting it first. An
    /// exception of a callback propagates; the plan and the step counter stay as they
    /// were.
    #[pyo3(signature = (state, callbacks=None, candidates=None, shift=true))]
    fn command<'py>(
        &self,
        py: Python<'py>,
        state: &[u8],
        callbacks: Option<&Bound<'py, PyAny>>,
        candidates: Option<&[u8]>,
        shift: bool,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let state = floats(state, "state")?;
        let mut inner = self.lock()?;
        let candidates = match candidates {
            Some(raw) => floats(raw, "candidates")?,
            None => Vec::new(),
        };
        let hm = inner.solution().plan.len();
        let room = MAX_CANDIDATES - self.learned_candidates;
        if !candidates.len().is_multiple_of(hm) || candidates.len() / hm > room {
            return Err(error(format!(
                "candidates: {} values are not whole plans of H x m = {hm}, at most \
                 {room} of them",
                candidates.len()
            )));
        }
        let features = match &*inner {
            Engine::Compiled(mppi) if self.learned => {
                [&state[..], mppi.dynamics().params()].concat()
            }
            _ => Vec::new(),
        };
        *lock(&self.next, "planner")? = Next {
            keep: !shift,
            candidates,
            features,
        };
        let planned = command_with(py, &mut inner, &state, callbacks);
        *lock(&self.next, "planner")? = Next::default();
        planned
    }

    /// The mean the last iteration sampled around (float32 bytes, H x m).
    fn mean<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(bytes(py, self.lock()?.mean()))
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

/// One planning step of the locked engine (see [`ModelPlanner::command`]).
fn command_with<'py>(
    py: Python<'py>,
    inner: &mut Engine,
    state: &[Real],
    callbacks: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyBytes>> {
    match (inner, callbacks) {
        (Engine::Compiled(mppi), _) => {
            let planned = py.detach(|| mppi.command(state).map(<[Real]>::to_vec));
            Ok(bytes(py, &planned.map_err(error)?))
        }
        (Engine::Callbacks(mppi), Some(object)) => {
            let mut problem = Callbacks { py, object };
            match mppi.command(state, &mut problem) {
                Ok(u) => Ok(bytes(py, u)),
                Err(PlanError::State(e)) => Err(error(e)),
                Err(PlanError::Problem(e)) => Err(e),
            }
        }
        (Engine::Callbacks(_), None) => Err(error("a planner over callbacks needs them")),
    }
}

/// The warm start of the trained model in `dir` for a planner over `model` planning
/// `horizon` steps: the model must have been trained on a task of these programs (its
/// card's checksums), and see [state ‖ parameters].
fn learned_warm_start(
    dir: &Path,
    proposal: &str,
    model: &Model,
    horizon: usize,
) -> PyResult<LearnedWarmStart> {
    let proposal = match proposal {
        "candidate" => Proposal::Candidate,
        "replace" => Proposal::Replace,
        other => {
            return Err(error(format!(
                "proposal: \"candidate\" or \"replace\", not {other:?}"
            )));
        }
    };
    let trained = TrainedModel::load(dir).map_err(error)?;
    let card = &trained.card;
    let Some(trained_on) = &card.task_programs else {
        return Err(error(format!(
            "model: {} was trained on the built-in task `{}`, not on a tmppi.Task of this \
             model's programs",
            dir.display(),
            card.task
        )));
    };
    let ours = model_checksums(model);
    for program in ["dynamics", "stage", "terminal"] {
        if trained_on.get(program) != ours.get(program) {
            return Err(error(format!(
                "model: {} was trained on the task `{}`, whose {program} program differs \
                 from this planner's ({} there, {} here)",
                dir.display(),
                card.task,
                trained_on.get(program).unwrap_or(&serde_json::Value::Null),
                ours[program]
            )));
        }
    }
    let dim = model.state_dim() + model.params().len();
    trained
        .check_fits(&card.task, dim, model.control_dim(), horizon)
        .map_err(error)?;
    LearnedWarmStart::new(&trained, model.control_bounds(), proposal).map_err(error)
}
