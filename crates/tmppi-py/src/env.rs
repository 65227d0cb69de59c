//! The tasks and the planner: [`Env`] (an episode of a registered task, type-erased as
//! [`DynEnv`]) and [`Planner`] (a method's policy for that task, type-erased as a
//! [`PolicyHandle`] that only an env of its own type can drive).

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use tmppi::{ControlBounds, Controller, Dynamics, MppiConfig, Real, Solution, StateError};
use tmppi_envs::episode::{Env as TaskEnv, EpisodeOutcome, Observer, StepRecord, Termination};
use tmppi_envs::registry::TaskKind;
use tmppi_envs::task::{Task, TaskVisitor};
use tmppi_learn::features::FeatureLayout;
use tmppi_learn::method::{BoxedPolicy, Method, MethodPolicy, Sampler};
use tmppi_learn::train::TrainedModel;

use crate::learn::Model;
use crate::{SIGNAL_POLL, bytes, error, floats, lock};

/// An episode of some task, whatever its type.
pub(crate) trait DynEnv: Send {
    /// Starts the episode of `seed` of the same task from its first state.
    fn reset(&mut self, seed: u64) -> Result<(), String>;
    fn name(&self) -> &'static str;
    fn state(&self) -> &[Real];
    fn steps(&self) -> usize;
    fn step_budget(&self) -> usize;
    fn state_names(&self) -> &'static [&'static str];
    fn control_names(&self) -> &'static [&'static str];
    fn bounds(&self) -> ControlBounds;
    fn obstacles(&self) -> (Vec<Real>, Real, usize);
    fn features(&self, layout: FeatureLayout) -> Result<Vec<Real>, String>;
    fn default_mppi(&self) -> MppiConfig;
    /// Where the episode stands after the last step.
    fn progress(&self) -> Termination;
    fn step(&mut self, control: &[Real]) -> (Real, Termination);
    /// The policy of `method` for envs of this type.
    fn policy(
        &mut self,
        method: Method,
        config: MppiConfig,
        model: Option<&TrainedModel>,
    ) -> Result<Box<dyn PolicyHandle>, String>;
    /// Plans for the current instant with `policy` (made by [`DynEnv::policy`] for an env
    /// of the same type) and returns the control.
    fn act(&mut self, policy: &mut dyn PolicyHandle) -> Result<Vec<Real>, String>;
    /// Runs the episode to its end with `policy`.
    fn run(&mut self, policy: &mut dyn PolicyHandle) -> Result<Driven, String>;
}

/// A method's policy, whatever its task: what needs no env. It is the
/// [`BoxedPolicy`] of the env type it was made for, which takes it back by downcasting
/// ([`policy_of`]).
pub(crate) trait PolicyHandle: Send {
    fn reset(&mut self, seed: u64);
    fn solution(&self) -> &Solution;
    fn sampler(&self) -> &dyn Sampler;
    fn as_any(&mut self) -> &mut dyn Any;
}

impl<E: TaskEnv> PolicyHandle for BoxedPolicy<E> {
    fn reset(&mut self, seed: u64) {
        Controller::reset(self, seed);
    }
    fn solution(&self) -> &Solution {
        Controller::solution(self)
    }
    fn sampler(&self) -> &dyn Sampler {
        MethodPolicy::sampler(&**self)
    }
    fn as_any(&mut self) -> &mut dyn Any {
        self
    }
}

/// The states every sample of the last iteration reached (K × H × n), if recorded.
pub(crate) fn sampled_states(sampler: &dyn Sampler) -> Option<Vec<Real>> {
    let per_sample = sampler.config().horizon * sampler.state_dim();
    let mut all = vec![0.0; sampler.sample_count() * per_sample];
    for (k, out) in all.chunks_exact_mut(per_sample).enumerate() {
        if !sampler.sampled_states(k, out) {
            return None;
        }
    }
    Some(all)
}

/// A whole episode: its outcome, the states (the first, then after every step) and the
/// controls applied.
pub(crate) struct Driven {
    outcome: EpisodeOutcome,
    states: Vec<Real>,
    controls: Vec<Real>,
    /// The signal's error (Ctrl-C's `KeyboardInterrupt`) that stopped the episode.
    interrupted: Option<PyErr>,
}

/// Records the states and controls of an episode, and stops it on Ctrl-C: every
/// [`SIGNAL_POLL`] it takes the GIL back for a moment to run Python's signal handlers.
struct Trajectory {
    states: Vec<Real>,
    controls: Vec<Real>,
    last_look: Instant,
    interrupted: Option<PyErr>,
}

impl<E: TaskEnv, P> Observer<E, P> for Trajectory {
    fn on_start(&mut self, env: &E) {
        self.states.extend_from_slice(env.state());
    }
    fn on_step(&mut self, record: &StepRecord<'_>, env: &E) {
        self.states.extend_from_slice(env.state());
        self.controls.extend_from_slice(record.control);
    }
    fn stop(&mut self) -> bool {
        if self.last_look.elapsed() < SIGNAL_POLL {
            return false;
        }
        self.last_look = Instant::now();
        self.interrupted = Python::attach(|py| py.check_signals()).err();
        self.interrupted.is_some()
    }
}

/// Runs the episode of `env` to its end with `policy`, recording it.
fn drive<E: TaskEnv>(env: &mut E, policy: &mut BoxedPolicy<E>) -> Result<Driven, StateError> {
    let mut trajectory = Trajectory {
        states: Vec::new(),
        controls: Vec::new(),
        last_look: Instant::now(),
        interrupted: None,
    };
    let outcome = tmppi_envs::episode::run_episode(env, policy, &mut [&mut trajectory])?;
    Ok(Driven {
        outcome,
        states: trajectory.states,
        controls: trajectory.controls,
        interrupted: trajectory.interrupted,
    })
}

/// An episode of a concrete task type, where it stands, and the task that makes the
/// next one (so that a reset does not build the task again, a racing track's lane
/// field above all).
struct Live<T: Task> {
    task: T,
    moving_obstacles: usize,
    env: T::Env,
    progress: Termination,
}

/// The policy inside `policy`, which must have been made for envs of type `E`.
fn policy_of<'a, E: TaskEnv>(
    policy: &'a mut dyn PolicyHandle,
    env: &E,
) -> Result<&'a mut BoxedPolicy<E>, String> {
    let handle = policy.as_any().downcast_mut::<BoxedPolicy<E>>();
    handle.ok_or_else(|| {
        format!(
            "this planner was made for another task than `{}`: make it with this env",
            env.name()
        )
    })
}

impl<T: Task> DynEnv for Live<T> {
    fn reset(&mut self, seed: u64) -> Result<(), String> {
        let env = self.task.episode(seed, self.moving_obstacles);
        self.env = env.map_err(|e| e.to_string())?;
        self.progress = Termination::Running;
        Ok(())
    }
    fn name(&self) -> &'static str {
        self.env.name()
    }
    fn state(&self) -> &[Real] {
        self.env.state()
    }
    fn steps(&self) -> usize {
        self.env.steps()
    }
    fn step_budget(&self) -> usize {
        self.env.step_budget()
    }
    fn state_names(&self) -> &'static [&'static str] {
        self.env.state_names()
    }
    fn control_names(&self) -> &'static [&'static str] {
        self.env.control_names()
    }
    fn bounds(&self) -> ControlBounds {
        self.env.dynamics().control_bounds()
    }
    fn obstacles(&self) -> (Vec<Real>, Real, usize) {
        let o = self.env.obstacles();
        (o.centres().concat(), o.radius(), o.moving())
    }
    fn features(&self, layout: FeatureLayout) -> Result<Vec<Real>, String> {
        let mut out = vec![0.0; layout.dim(&self.env).map_err(|e| e.to_string())?];
        layout.write(&self.env, &mut out);
        Ok(out)
    }
    fn default_mppi(&self) -> MppiConfig {
        self.env.default_mppi()
    }
    fn progress(&self) -> Termination {
        self.progress
    }
    fn step(&mut self, control: &[Real]) -> (Real, Termination) {
        let r = self.env.step(control);
        self.progress = r.termination;
        (r.stage_cost, r.termination)
    }
    fn policy(
        &mut self,
        method: Method,
        config: MppiConfig,
        model: Option<&TrainedModel>,
    ) -> Result<Box<dyn PolicyHandle>, String> {
        let policy = method
            .policy(&self.env, config, model)
            .map_err(|e| format!("cannot plan with {}: {e}", method.name()))?;
        Ok(Box::new(policy))
    }
    fn act(&mut self, policy: &mut dyn PolicyHandle) -> Result<Vec<Real>, String> {
        if self.progress != Termination::Running {
            return Err("the episode has ended: reset the env first".into());
        }
        let policy = policy_of(policy, &self.env)?;
        policy
            .act(&self.env)
            .map(<[Real]>::to_vec)
            .map_err(|e| e.to_string())
    }
    fn run(&mut self, policy: &mut dyn PolicyHandle) -> Result<Driven, String> {
        if self.env.steps() > 0 {
            return Err(format!(
                "the episode has already run {} steps: reset the env first",
                self.env.steps()
            ));
        }
        let policy = policy_of(policy, &self.env)?;
        let driven = drive(&mut self.env, policy).map_err(|e| e.to_string())?;
        self.progress = driven.outcome.termination;
        Ok(driven)
    }
}

/// Builds the episode of a seed.
struct Episode {
    seed: u64,
    moving: usize,
}

impl TaskVisitor for Episode {
    type Output = Result<(Box<dyn DynEnv>, String), String>;
    fn visit<T: Task>(self, task: T) -> Self::Output {
        let env = task
            .episode(self.seed, self.moving)
            .map_err(|e| e.to_string())?;
        let description = task.describe().to_string();
        let live = Live {
            task,
            moving_obstacles: self.moving,
            env,
            progress: Termination::Running,
        };
        Ok((Box::new(live), description))
    }
}

/// An episode of a registered task (`tmppi.make` wraps it as a gymnasium env).
#[pyclass(module = "tmppi._tmppi")]
pub struct Env {
    kind: TaskKind,
    description: String,
    live: Mutex<Box<dyn DynEnv>>,
}

#[pymethods]
impl Env {
    /// The episode of `seed` (the map of `tmppi run --seed SEED`) of the task `task`.
    #[new]
    #[pyo3(signature = (task, seed=0, moving_obstacles=0, predict_motion=false, track=None, track_scale=None, heading_indicator=false))]
    fn new(
        task: &str,
        seed: u64,
        moving_obstacles: usize,
        predict_motion: bool,
        track: Option<PathBuf>,
        track_scale: Option<Real>,
        heading_indicator: bool,
    ) -> PyResult<Self> {
        let kind: TaskKind = task.parse().map_err(error)?;
        if track.is_none() && track_scale.is_some() {
            return Err(error("track_scale needs a track"));
        }
        let options = tmppi_envs::task::given([
            (
                "moving_obstacles",
                (moving_obstacles > 0).then(|| moving_obstacles.into()),
            ),
            ("predict_motion", predict_motion.then_some(true.into())),
            ("track", track.map(|p| p.display().to_string().into())),
            ("track_scale", track_scale.map(Into::into)),
            (
                "heading_indicator",
                heading_indicator.then_some(true.into()),
            ),
        ]);
        let episode = Episode {
            seed,
            moving: moving_obstacles,
        };
        let (live, description) = kind
            .visit(&options, episode)
            .map_err(error)?
            .map_err(error)?;
        Ok(Self {
            kind,
            description,
            live: Mutex::new(live),
        })
    }

    /// Starts the episode of `seed` again from its first state.
    fn reset(&self, py: Python<'_>, seed: u64) -> PyResult<()> {
        let mut live = lock(&self.live, "env")?;
        let live: &mut dyn DynEnv = &mut **live;
        // A panic in the task's code must not poison the env: the episode is replaced
        // only once it is built, so on a panic the env is the one before.
        let reset = || catch_unwind(AssertUnwindSafe(|| live.reset(seed)));
        match py.detach(reset) {
            Ok(result) => result.map_err(error),
            Err(_) => Err(error(format!(
                "building the episode of seed {seed} failed (a panic)"
            ))),
        }
    }

    /// Applies a control (float32 bytes; clamped to the bounds) for one step: the stage
    /// cost and the progress (`running`, `success`, `collision`, `timeout`).
    fn step(&self, control: &[u8]) -> PyResult<(Real, String)> {
        let control = floats(control, "control")?;
        let mut live = lock(&self.live, "env")?;
        let m = live.control_names().len();
        if control.len() != m {
            return Err(error(format!(
                "the control has {} entries but {} takes {m} ({})",
                control.len(),
                live.name(),
                live.control_names().join(", ")
            )));
        }
        if let Some(i) = control.iter().position(|v| !v.is_finite()) {
            return Err(error(format!(
                "control[{i}] is {}: not a number",
                control[i]
            )));
        }
        if live.progress() != Termination::Running {
            return Err(error(format!(
                "the episode has ended ({}): reset the env first",
                progress_name(live.progress())
            )));
        }
        let (cost, progress) = live.step(&control);
        Ok((cost, progress_name(progress)))
    }

    /// The true state (float32 bytes).
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(bytes(py, lock(&self.live, "env")?.state()))
    }

    /// The feature vector the learned warm start sees (`study` or `robot-frame`).
    #[pyo3(signature = (layout="study"))]
    fn features<'py>(&self, py: Python<'py>, layout: &str) -> PyResult<Bound<'py, PyBytes>> {
        let layout: FeatureLayout =
            serde_json::from_value(serde_json::json!(layout)).map_err(|_| {
                error(format!(
                    "`{layout}` is not a feature layout (study, robot-frame)"
                ))
            })?;
        let values = lock(&self.live, "env")?.features(layout).map_err(error)?;
        Ok(bytes(py, &values))
    }

    /// The obstacle centres (float32 bytes, N × 2), their radius and how many move.
    fn obstacles<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyBytes>, Real, usize)> {
        let (centres, radius, moving) = lock(&self.live, "env")?.obstacles();
        Ok((bytes(py, &centres), radius, moving))
    }

    /// The task's name.
    #[getter]
    fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// Steps executed so far.
    #[getter]
    fn steps(&self) -> PyResult<usize> {
        Ok(lock(&self.live, "env")?.steps())
    }

    /// The step budget (an episode that reaches it times out).
    #[getter]
    fn step_budget(&self) -> PyResult<usize> {
        Ok(lock(&self.live, "env")?.step_budget())
    }

    /// The names of the state entries, with units.
    #[getter]
    fn state_names(&self) -> PyResult<Vec<&'static str>> {
        Ok(lock(&self.live, "env")?.state_names().to_vec())
    }

    /// The names of the control entries, with units.
    #[getter]
    fn control_names(&self) -> PyResult<Vec<&'static str>> {
        Ok(lock(&self.live, "env")?.control_names().to_vec())
    }

    /// The control bounds: (lower, upper).
    #[getter]
    fn bounds(&self) -> PyResult<(Vec<Real>, Vec<Real>)> {
        let b = lock(&self.live, "env")?.bounds();
        Ok((b.lower, b.upper))
    }

    /// The study's MPPI settings for the task (JSON).
    fn default_mppi(&self) -> PyResult<String> {
        serde_json::to_string(&lock(&self.live, "env")?.default_mppi()).map_err(error)
    }

    /// The settings that made the episodes (JSON), as `tmppi run` records them.
    #[getter]
    fn description(&self) -> &str {
        &self.description
    }
}

fn progress_name(p: Termination) -> String {
    format!("{p:?}").to_lowercase()
}

/// A method's planner for the task of an env: MPPI, MPPI+shift, or a learned method
/// with its model.
#[pyclass(module = "tmppi._tmppi")]
pub struct Planner {
    task: &'static str,
    method: Method,
    config: MppiConfig,
    policy: Mutex<Box<dyn PolicyHandle>>,
}

#[pymethods]
impl Planner {
    /// The planner of `method` (a name of `tmppi eval`'s tables) for `env`'s task, with
    /// `config` (JSON: fields of the task's MPPI settings to change) and, for a learned
    /// method, its model.
    #[new]
    #[pyo3(signature = (env, method="MPPI", config="{}", model=None))]
    fn new(env: &Env, method: &str, config: &str, model: Option<&Model>) -> PyResult<Self> {
        let method = Method::from_name(method).map_err(error)?;
        let mut live = lock(&env.live, "env")?;
        let config = merged_config(live.default_mppi(), config)?;
        if method.is_matched() {
            return Err(error(format!(
                "{} is an evaluation's row, not a planner: give the baseline its K instead",
                method.name()
            )));
        }
        let model = model.map(Model::trained);
        let policy = live.policy(method, config.clone(), model).map_err(error)?;
        Ok(Self {
            task: env.kind.name(),
            method,
            config,
            policy: Mutex::new(policy),
        })
    }

    /// Forgets the plan and reseeds the sampling noise (as `tmppi run --seed` does).
    fn reset(&self, seed: u64) -> PyResult<()> {
        lock(&self.policy, "planner")?.reset(seed);
        Ok(())
    }

    /// Plans for `env`'s current instant and returns the control to apply (float32
    /// bytes); the GIL is released while it plans.
    fn command<'py>(&self, py: Python<'py>, env: &Env) -> PyResult<Bound<'py, PyBytes>> {
        let mut live = lock(&env.live, "env")?;
        let mut policy = lock(&self.policy, "planner")?;
        let (live, policy): (&mut dyn DynEnv, &mut dyn PolicyHandle) = (&mut **live, &mut **policy);
        let control = py.detach(|| live.act(policy)).map_err(error)?;
        Ok(bytes(py, &control))
    }

    /// The last planning step ([`solution_dict`]).
    fn solution<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        solution_dict(py, lock(&self.policy, "planner")?.solution())
    }

    /// The sample costs of the last iteration (float32 bytes, K).
    fn costs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(bytes(py, lock(&self.policy, "planner")?.sampler().costs()))
    }

    /// The sample weights of the last iteration (float32 bytes, K).
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(bytes(
            py,
            lock(&self.policy, "planner")?.sampler().weights(),
        ))
    }

    /// The states every sample reached (float32 bytes, K × H × n), or None unless the
    /// planner was made with `record_rollouts`.
    fn sampled_states<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyBytes>>> {
        let states = sampled_states(lock(&self.policy, "planner")?.sampler());
        Ok(states.map(|v| bytes(py, &v)))
    }

    /// The MPPI settings in use (JSON).
    #[getter]
    fn config(&self) -> PyResult<String> {
        serde_json::to_string(&self.config).map_err(error)
    }

    /// The method's name.
    #[getter]
    fn method(&self) -> &'static str {
        self.method.name()
    }

    /// The task it plans for.
    #[getter]
    fn task(&self) -> &'static str {
        self.task
    }
}

/// A planning step's solution for Python: plan (float32 bytes, H × m), control_dim,
/// status, min and mean cost, effective sample size, collision share, finite samples,
/// chosen candidate, the planning time in ms, and the parallel sections on the
/// planner's own pool with those a helper took part in.
pub(crate) fn solution_dict<'py>(py: Python<'py>, s: &Solution) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("plan", bytes(py, &s.plan))?;
    d.set_item("control_dim", s.control_dim)?;
    d.set_item("status", format!("{:?}", s.status).to_lowercase())?;
    d.set_item("min_cost", s.min_cost)?;
    d.set_item("mean_cost", s.mean_cost)?;
    d.set_item("ess", s.effective_sample_size)?;
    d.set_item("collision_share", s.collision_share)?;
    d.set_item("finite_samples", s.finite_samples)?;
    d.set_item("chosen_candidate", s.chosen_candidate)?;
    d.set_item("rejected_candidates", s.rejected_candidates)?;
    d.set_item("planning_ms", s.planning_time.as_secs_f64() * 1e3)?;
    d.set_item("pool_sections", s.pool_sections)?;
    d.set_item("helped_sections", s.helped_sections)?;
    Ok(d)
}

/// The task's MPPI settings with the fields of the JSON object `changes` replaced; an
/// unknown field or a bad value is an error naming it.
pub(crate) fn merged_config(defaults: MppiConfig, changes: &str) -> PyResult<MppiConfig> {
    let changes: serde_json::Value =
        serde_json::from_str(changes).map_err(|e| error(format!("config: {e}")))?;
    let serde_json::Value::Object(changes) = changes else {
        return Err(error("config must be a JSON object"));
    };
    let mut config = serde_json::to_value(defaults).map_err(error)?;
    for (field, value) in changes {
        config[field] = value;
    }
    serde_json::from_value(config).map_err(|e| error(format!("planner settings: {e}")))
}

/// Runs `env`'s episode to its end with `planner` (both reset by the caller), the whole
/// closed loop in Rust with the GIL released: termination, steps, cost, the planning
/// time of each step (ms), the states (float32 bytes, (T + 1) × n) and the controls
/// (float32 bytes, T × m).
#[pyfunction]
pub fn run_episode<'py>(
    py: Python<'py>,
    env: &Env,
    planner: &Planner,
) -> PyResult<Bound<'py, PyDict>> {
    let mut live = lock(&env.live, "env")?;
    let mut policy = lock(&planner.policy, "planner")?;
    let (live, policy): (&mut dyn DynEnv, &mut dyn PolicyHandle) = (&mut **live, &mut **policy);
    let driven = py.detach(|| live.run(policy)).map_err(error)?;
    if let Some(signal) = driven.interrupted {
        return Err(signal);
    }
    let d = PyDict::new(py);
    let o = &driven.outcome;
    d.set_item("termination", progress_name(o.termination))?;
    d.set_item("steps", o.steps)?;
    d.set_item("cost", o.cost)?;
    d.set_item("planning_ms", o.planning_ms.clone())?;
    d.set_item("states", bytes(py, &driven.states))?;
    d.set_item("controls", bytes(py, &driven.controls))?;
    Ok(d)
}

/// The registered tasks' names.
#[pyfunction]
pub fn tasks() -> Vec<&'static str> {
    TaskKind::ALL.iter().map(|t| t.name()).collect()
}

/// The methods' names, as `tmppi eval`'s tables write them.
#[pyfunction]
pub fn methods() -> Vec<&'static str> {
    Method::ALL.iter().map(|m| m.name()).collect()
}

/// A learned method's model labels and proposal, or a baseline's nothing.
type Learned = Option<(String, String)>;

/// The method table ([`Method`]): each method's name, the labels of the model it needs
/// and how its plan enters MPPI, as a model's card and `Planner(proposal=…)` spell them
/// (none for the baselines), and its colour in the figures (RGB).
#[pyfunction]
pub fn method_table() -> PyResult<Vec<(&'static str, Learned, [u8; 3])>> {
    let spelled = |value: serde_json::Value| value.as_str().map_or_else(String::new, String::from);
    Method::ALL
        .iter()
        .map(|&m| {
            let learned = match m.learned() {
                Some((labels, proposal)) => Some((
                    spelled(serde_json::to_value(labels).map_err(error)?),
                    spelled(serde_json::to_value(proposal).map_err(error)?),
                )),
                None => None,
            };
            Ok((m.name(), learned, m.colour()))
        })
        .collect()
}
