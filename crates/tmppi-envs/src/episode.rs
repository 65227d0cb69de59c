//! The closed loop shared by every job: plan, apply the first control, advance.
//!
//! `run`, `collect` and `eval` are this one loop with different [`Observer`]s
//! (recording a trajectory or a dataset, logging, timing).

use std::time::Duration;

use crate::obstacles::Obstacles;
use tmppi::{Controller, Cost, Dynamics, Mppi, MppiConfig, Real, Solution, StateError, WarmStart};

/// How a step left the episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Progress {
    /// The episode goes on.
    Running,
    /// The goal was reached (navigation) or the lap completed (racing).
    Success,
    /// The new state collides (a failure).
    Collision,
    /// The step budget is spent (a failure).
    Timeout,
}

/// What one executed step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// Stage cost of the new state (collision penalty included).
    pub stage_cost: Real,
    /// Where the episode stands after the step.
    pub progress: Progress,
}

/// A task in closed loop: the true state, the world around it, and the planning problem
/// for the current instant.
pub trait Env {
    /// The dynamics the planner rolls out.
    type Dynamics: Dynamics;
    /// The planning cost (updated before every planning step).
    type Cost: Cost;

    /// The task's name (`nav2d`, `racing`).
    fn name(&self) -> &'static str;
    /// The true state now.
    fn state(&self) -> &[Real];
    /// Names of the state entries, with units (for tables).
    fn state_names(&self) -> &'static [&'static str];
    /// Names of the control entries, with units.
    fn control_names(&self) -> &'static [&'static str];
    /// The obstacles now.
    fn obstacles(&self) -> &Obstacles;
    /// Steps executed so far.
    fn steps(&self) -> usize;
    /// The step budget.
    fn step_budget(&self) -> usize;
    /// The planner's dynamics.
    fn dynamics(&self) -> Self::Dynamics;
    /// A planning cost for horizon `horizon`, set to the current instant.
    fn planning_cost(&self, horizon: usize) -> Self::Cost;
    /// Brings `cost` to the current instant (obstacles where they are now, the reference
    /// from the current progress).
    fn update_planning_cost(&self, cost: &mut Self::Cost);
    /// Applies `control` (clamped to the bounds) for one step and advances the world.
    fn step(&mut self, control: &[Real]) -> StepResult;
    /// Length of the feature vector of the learned warm start.
    fn feature_dim(&self) -> usize;
    /// Writes the feature vector [state ‖ context] of the current instant.
    fn features(&self, out: &mut [Real]);
    /// The study's MPPI settings for this task.
    fn default_mppi(&self) -> MppiConfig;
}

/// Something that chooses the control for the current instant of an [`Env`]: MPPI, or
/// TransformerMPPI.
pub trait Policy<E: Env> {
    /// Starts an episode with sampling seed `seed`.
    fn reset(&mut self, seed: u64);
    /// Plans for the env's current instant and returns the control to apply.
    fn act(&mut self, env: &E) -> Result<&[Real], StateError>;
    /// The last planning step's solution.
    fn solution(&self) -> &Solution;
}

impl<E: Env, W: WarmStart> Policy<E> for Mppi<E::Dynamics, E::Cost, W> {
    fn reset(&mut self, seed: u64) {
        Controller::reset(self, seed);
    }

    fn act(&mut self, env: &E) -> Result<&[Real], StateError> {
        env.update_planning_cost(self.cost_mut());
        self.command(env.state())
    }

    fn solution(&self) -> &Solution {
        Controller::solution(self)
    }
}

/// One executed step, as observers see it.
#[derive(Debug, Clone, Copy)]
pub struct StepRecord<'a> {
    /// Index of the step (0 for the first).
    pub index: usize,
    /// The state the step started from.
    pub state: &'a [Real],
    /// The control applied.
    pub control: &'a [Real],
    /// What the step did.
    pub result: StepResult,
    /// The planning time of this step.
    pub planning_time: Duration,
}

/// How an episode ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeOutcome {
    /// `success`, `collision` or `timeout`.
    pub termination: Progress,
    /// Steps executed.
    pub steps: usize,
    /// Sum of the stage costs of the executed steps.
    pub cost: f64,
    /// Planning time of each step, in milliseconds.
    pub planning_ms: Vec<f64>,
}

impl EpisodeOutcome {
    /// Whether the episode succeeded.
    pub fn success(&self) -> bool {
        self.termination == Progress::Success
    }

    /// Whether the episode ended in a collision.
    pub fn collision(&self) -> bool {
        self.termination == Progress::Collision
    }

    /// Mean planning time per step, in milliseconds.
    pub fn mean_planning_ms(&self) -> f64 {
        self.planning_ms.iter().sum::<f64>() / self.planning_ms.len().max(1) as f64
    }
}

/// Watches an episode: the hooks run in order around each step.
#[allow(unused_variables)]
pub trait Observer<E: Env, P> {
    /// Before the first step.
    fn on_start(&mut self, env: &E) {}
    /// After planning, before the control is applied.
    fn on_plan(&mut self, index: usize, env: &E, policy: &P) {}
    /// After the step.
    fn on_step(&mut self, record: &StepRecord<'_>, env: &E) {}
    /// When the episode has ended.
    fn on_end(&mut self, outcome: &EpisodeOutcome, env: &E) {}
}

/// Runs one episode of `env` with `policy` (already reset) to its end.
pub fn run_episode<E: Env, P: Policy<E>>(
    env: &mut E,
    policy: &mut P,
    observers: &mut [&mut dyn Observer<E, P>],
) -> Result<EpisodeOutcome, StateError> {
    for o in observers.iter_mut() {
        o.on_start(env);
    }
    let mut cost = 0.0f64;
    let mut planning_ms = Vec::with_capacity(env.step_budget());
    let mut state = env.state().to_vec();
    let mut control = Vec::new();
    let termination = loop {
        let index = env.steps();
        state.clear();
        state.extend_from_slice(env.state());
        control.clear();
        control.extend_from_slice(policy.act(env)?);
        let planning_time = policy.solution().planning_time;
        for o in observers.iter_mut() {
            o.on_plan(index, env, policy);
        }
        let result = env.step(&control);
        cost += result.stage_cost as f64;
        planning_ms.push(planning_time.as_secs_f64() * 1e3);
        let record = StepRecord {
            index,
            state: &state,
            control: &control,
            result,
            planning_time,
        };
        for o in observers.iter_mut() {
            o.on_step(&record, env);
        }
        if result.progress != Progress::Running {
            break result.progress;
        }
    };
    let outcome = EpisodeOutcome {
        termination,
        steps: env.steps(),
        cost,
        planning_ms,
    };
    for o in observers.iter_mut() {
        o.on_end(&outcome, env);
    }
    Ok(outcome)
}
