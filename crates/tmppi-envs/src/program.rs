//! A task made of programs ([`tmppi::program`]): its dynamics, stage cost, optional
//! terminal cost and optional success test are data (a model traced from numpy, or
//! written as operations), its episodes' start states and parameters come from a
//! [`Starts`] of the caller's (Python's `reset(seed)`), so a task defined outside the
//! crates runs natively and in parallel through every job, as the built-in ones do.
//!
//! An episode of seed s starts at `starts.start(s)` = (x₀, p): the state and the values
//! of the programs' parameters (a goal, obstacle centres), fixed for the episode. A step
//! applies the clamped control through the dynamics (horizon step 0), scores the state
//! reached with the stage cost, and ends the episode when the success program gives
//! anything but 0 there (success), when the state is no longer finite (a failure,
//! reported as a collision) or at the step budget (a timeout). The learned warm start
//! sees [x ‖ p] (its history the recent states). [`ProgramTask::describe`] holds the
//! programs' checksums, so the files of a task record which programs made them and a
//! task whose programs changed is refused where its files are reused.

use std::sync::Arc;

use serde_json::json;
use tmppi::program::{Model, Program};
use tmppi::{Cost, Dynamics, MppiConfig, Real};

use crate::EnvError;
use crate::episode::{Env, StepResult, Termination};
use crate::task::{MapView, Task, refuse};

/// The entry of a program task's description ([`ProgramTask::describe`]) that
/// identifies it beyond its name: its programs' checksums. A dataset records it (in its
/// task's description), a model's card copies it, and a model is refused on a task with
/// other programs.
pub const IDENTITY: &str = "programs_sha256";

/// Where a program task's episodes start: the state and the parameters of a seed.
pub trait Starts: Send + Sync + 'static {
    /// The start state and the parameter values of episode `seed` (checked by the task:
    /// their lengths, and that they are finite).
    fn start(&self, seed: u64) -> Result<(Vec<Real>, Vec<Real>), EnvError>;
}

/// What a program task is made of.
pub struct ProgramSpec {
    /// Its name, in files and messages.
    pub name: String,
    /// The dynamics, stage and terminal costs, bounds and parameter count.
    pub model: Model,
    /// Success where it gives anything but 0 on the state reached (one output), if any.
    pub success: Option<Program>,
    /// The state entries' names (n of them).
    pub state_names: Vec<String>,
    /// The control entries' names (m of them).
    pub control_names: Vec<String>,
    /// The parameters' names and sizes, in the programs' order (their sizes add up to
    /// the model's parameter count).
    pub params: Vec<(String, usize)>,
    /// The step budget of an episode.
    pub steps: usize,
    /// The task's MPPI settings.
    pub mppi: MppiConfig,
    /// Where the episodes start.
    pub starts: Box<dyn Starts>,
}

/// A task made of programs (see the module).
#[derive(Clone)]
pub struct ProgramTask {
    spec: Arc<ProgramSpec>,
    names: Names,
}

/// The names an [`Env`] hands out for the life of the process: a task's are made
/// once, when it is.
#[derive(Clone, Copy)]
struct Names {
    task: &'static str,
    states: &'static [&'static str],
    controls: &'static [&'static str],
}

fn leak(names: &[String]) -> &'static [&'static str] {
    let names: Vec<&'static str> = names.iter().map(|n| &*n.clone().leak()).collect();
    names.leak()
}

impl ProgramTask {
    /// The task of `spec`, checked: the names against the dimensions, the parameters'
    /// sizes against the model, the success program's outputs, the budget and the MPPI
    /// settings.
    pub fn from_spec(spec: ProgramSpec) -> Result<Self, EnvError> {
        let invalid = |field: &str, reason: String| EnvError::InvalidConfig {
            field: field.into(),
            reason,
        };
        let (n, m) = (spec.model.state_dim(), spec.model.control_dim());
        if spec.name.trim().is_empty() {
            return Err(invalid("name", "must not be empty".into()));
        }
        if spec.state_names.len() != n || spec.control_names.len() != m {
            return Err(invalid(
                "names",
                format!(
                    "{} state and {} control names for n = {n} and m = {m}",
                    spec.state_names.len(),
                    spec.control_names.len()
                ),
            ));
        }
        let sizes: usize = spec.params.iter().map(|p| p.1).sum();
        if sizes != spec.model.params().len() {
            return Err(invalid(
                "params",
                format!(
                    "sizes adding up to {sizes}, but the programs have {} parameters",
                    spec.model.params().len()
                ),
            ));
        }
        if let Some(success) = &spec.success
            && success.outputs().len() != 1
        {
            return Err(invalid(
                "success",
                format!("outputs {} values, not one", success.outputs().len()),
            ));
        }
        if spec.steps == 0 {
            return Err(invalid("steps", "must be at least 1".into()));
        }
        spec.mppi
            .validate(m)
            .map_err(|e| invalid("mppi", e.to_string()))?;
        let names = Names {
            task: spec.name.clone().leak(),
            states: leak(&spec.state_names),
            controls: leak(&spec.control_names),
        };
        Ok(Self {
            spec: Arc::new(spec),
            names,
        })
    }

    /// The checksums of its programs (SHA-256 of their operations and outputs as JSON).
    pub fn checksums(&self) -> serde_json::Value {
        let mut sums = model_checksums(&self.spec.model);
        sums["success"] = json!(self.spec.success.as_ref().map(program_sha256));
        sums
    }
}

/// The checksums of a model's programs, as a program task records them (its
/// [`IDENTITY`] entry, but for the success program).
pub fn model_checksums(model: &Model) -> serde_json::Value {
    json!({
        "dynamics": program_sha256(model.dynamics_program()),
        "stage": program_sha256(model.stage_program()),
        "terminal": model.terminal_program().map(program_sha256),
    })
}

/// The SHA-256 of a program's operations and outputs as JSON, in hex.
pub fn program_sha256(program: &Program) -> String {
    sha256_hex(&serde_json::to_vec(program).unwrap_or_default())
}

/// The SHA-256 of `bytes`, as 64 lowercase hex digits.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    format!("{:x}", sha2::Sha256::digest(bytes))
}

impl Task for ProgramTask {
    type Env = ProgramEnv;
    /// It has none: it is made from its programs ([`ProgramTask::from_spec`]).
    type Options = serde_json::Map<String, serde_json::Value>;
    const NAME: &'static str = "program";

    fn new(_options: Self::Options) -> Result<Self, EnvError> {
        Err(EnvError::InvalidConfig {
            field: "task".into(),
            reason: "a program task is made from its programs (ProgramTask::from_spec, \
                     tmppi.Task in Python), not from options"
                .into(),
        })
    }

    fn name(&self) -> &'static str {
        self.names.task
    }

    fn episode(&self, seed: u64, moving_obstacles: usize) -> Result<ProgramEnv, EnvError> {
        refuse(self.names.task, "moving_obstacles", moving_obstacles > 0)?;
        let spec = &self.spec;
        let (state, params) = spec.starts.start(seed)?;
        let invalid = |reason: String| EnvError::InvalidConfig {
            field: "reset".into(),
            reason: format!("the task `{}`, seed {seed}: {reason}", spec.name),
        };
        let (n, p) = (spec.model.state_dim(), spec.model.params().len());
        if state.len() != n || params.len() != p {
            return Err(invalid(format!(
                "gave a state of {} entries and {} parameter values, not {n} and {p}",
                state.len(),
                params.len()
            )));
        }
        if let Some(i) = state.iter().position(|x| !x.is_finite()) {
            return Err(invalid(format!("state entry {i} is {}", state[i])));
        }
        if let Some(i) = params.iter().position(|x| !x.is_finite()) {
            return Err(invalid(format!("parameter value {i} is {}", params[i])));
        }
        let mut model = spec.model.clone();
        model.params_mut().copy_from_slice(&params);
        Ok(ProgramEnv {
            spec: Arc::clone(spec),
            names: self.names,
            model,
            state,
            params,
            steps: 0,
        })
    }

    fn describe(&self) -> serde_json::Value {
        let spec = &self.spec;
        let bounds = spec.model.control_bounds();
        let mut description = json!({
            "name": spec.name,
            "state": spec.state_names,
            "controls": spec.control_names,
            "control_bounds": [bounds.lower, bounds.upper],
            "params": spec.params.iter().map(|(name, size)| json!({"name": name, "size": size})).collect::<Vec<_>>(),
            "steps": spec.steps,
        });
        description[IDENTITY] = self.checksums();
        description
    }

    fn map(&self) -> MapView {
        MapView {
            bounds: crate::bounds::Bounds::square(10.0),
            goal: None,
            lane: None,
        }
    }
}

/// An episode of a [`ProgramTask`].
pub struct ProgramEnv {
    spec: Arc<ProgramSpec>,
    names: Names,
    /// The programs, with this episode's parameters.
    model: Model,
    state: Vec<Real>,
    params: Vec<Real>,
    steps: usize,
}

impl Env for ProgramEnv {
    type Dynamics = Model;
    type Cost = Model;

    fn name(&self) -> &'static str {
        self.names.task
    }
    fn state(&self) -> &[Real] {
        &self.state
    }
    fn state_names(&self) -> &'static [&'static str] {
        self.names.states
    }
    fn control_names(&self) -> &'static [&'static str] {
        self.names.controls
    }
    fn position_of(&self, state: &[Real]) -> [Real; 2] {
        [state[0], state.get(1).copied().unwrap_or(0.0)]
    }
    fn steps(&self) -> usize {
        self.steps
    }
    fn step_budget(&self) -> usize {
        self.spec.steps
    }
    fn dynamics(&self) -> Model {
        self.model.clone()
    }
    fn planning_cost(&self, _horizon: usize) -> Model {
        self.model.clone()
    }
    fn update_planning_cost(&self, _cost: &mut Model) {}

    fn step(&mut self, control: &[Real]) -> StepResult {
        let mut u = control.to_vec();
        self.model.control_bounds().clamp(&mut u);
        let mut next = vec![0.0; self.state.len()];
        self.model.step(&self.state, &u, 0, &mut next);
        let stage_cost = self.model.stage(&next, &u, 0).cost;
        self.state = next;
        self.steps += 1;
        let succeeded = self.spec.success.as_ref().is_some_and(|success| {
            let mut out = [0.0];
            success.eval(&self.state, &u, 0, &self.params, &mut out);
            out[0] != 0.0
        });
        let termination = if !self.state.iter().all(|x| x.is_finite()) {
            Termination::Collision
        } else if succeeded {
            Termination::Success
        } else if self.steps >= self.spec.steps {
            Termination::Timeout
        } else {
            Termination::Running
        };
        StepResult {
            stage_cost,
            termination,
        }
    }

    fn feature_dim(&self) -> usize {
        self.state.len() + self.params.len()
    }
    fn features(&self, out: &mut [Real]) {
        let (state, params) = out.split_at_mut(self.state.len());
        state.copy_from_slice(&self.state);
        params.copy_from_slice(&self.params);
    }
    fn default_mppi(&self) -> MppiConfig {
        self.spec.mppi.clone()
    }
}
