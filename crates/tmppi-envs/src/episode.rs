//! The closed loop shared by every job: plan, apply the first control, advance.
//!
//! `run`, `collect` and `eval` are this one loop with different [`Observer`]s
//! (recording a trajectory or a dataset, logging, timing).

use std::time::Duration;

use crate::obstacles::Obstacles;
use tmppi::{
    ConfigError, Controller, Cost, Dynamics, Mppi, MppiConfig, Real, StateError, WarmStart,
};

/// How a step left the episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Termination {
    /// The episode goes on.
    Running,
    /// The goal was reached (navigation) or the lap completed (racing).
    Success,
    /// The new state collides (a failure).
    Collision,
    /// The step budget is spent (a failure).
    Timeout,
}

/// The point `p` in the frame of a robot at `origin` heading `heading`: (forward, left).
pub fn in_robot_frame(p: [Real; 2], origin: [Real; 2], heading: Real) -> [Real; 2] {
    let (s, c) = heading.sin_cos();
    let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
    [c * dx + s * dy, -s * dx + c * dy]
}

/// Writes the obstacle centres nearest `origin`, nearest first (ties by index), in the
/// robot's frame, two entries each, into `out` (as many as it holds); missing ones are
/// far ahead (100 m), so the vector keeps its length. Allocates nothing.
pub fn nearest_in_robot_frame(
    centres: &[[Real; 2]],
    origin: [Real; 2],
    heading: Real,
    out: &mut [Real],
) {
    let key = |i: usize| {
        let r = in_robot_frame(centres[i], origin, heading);
        (r[0] * r[0] + r[1] * r[1], i, r)
    };
    let before = |a: &(Real, usize, [Real; 2]), b: &(Real, usize, [Real; 2])| {
        a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
    };
    let mut last: Option<(Real, usize, [Real; 2])> = None;
    for dst in out.chunks_exact_mut(2) {
        last = (0..centres.len())
            .map(key)
            .filter(|k| last.is_none_or(|l| before(k, &l).is_gt()))
            .min_by(before);
        match last {
            Some(k) => dst.copy_from_slice(&k.2),
            None => {
                // Fewer obstacles than slots: the rest far ahead.
                dst.copy_from_slice(&[100.0, 0.0]);
                last = Some((Real::INFINITY, usize::MAX, [0.0; 2]));
            }
        }
    }
}

/// What one executed step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// Stage cost of the new state (collision penalty included).
    pub stage_cost: Real,
    /// Where the episode stands after the step.
    pub termination: Termination,
}

/// A task in closed loop: the true state, the world around it, and the planning problem
/// for the current instant.
///
/// An env and its problem own their data (`Send + 'static`), so a planner of one can be
/// moved to another thread or boxed behind a type-erased handle (the Python bindings).
pub trait Env: Send + 'static {
    /// The dynamics the planner rolls out.
    type Dynamics: Dynamics + Send + 'static;
    /// The planning cost (updated before every planning step).
    type Cost: Cost + Send + 'static;

    /// The task's name (`nav2d`, `racing`).
    fn name(&self) -> &'static str;
    /// The true state now.
    fn state(&self) -> &[Real];
    /// Names of the state entries, with units (for tables).
    fn state_names(&self) -> &'static [&'static str];
    /// Names of the control entries, with units.
    fn control_names(&self) -> &'static [&'static str];
    /// Where `state` puts the robot in the plane (paths, pictures, robot-frame
    /// features): by default its first two entries.
    fn position_of(&self, state: &[Real]) -> [Real; 2] {
        [state[0], state[1]]
    }
    /// Where the robot is now.
    fn position(&self) -> [Real; 2] {
        self.position_of(self.state())
    }
    /// The obstacles now (none by default).
    fn obstacles(&self) -> &Obstacles {
        Obstacles::none()
    }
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
    /// Length of the robot-frame feature vector (the learned warm start's robot-frame layout), if the
    /// task has one (none by default).
    fn robot_frame_feature_dim(&self) -> Option<usize> {
        None
    }
    /// Writes the robot-frame feature vector (called only when
    /// [`Env::robot_frame_feature_dim`] is `Some`).
    fn robot_frame_features(&self, out: &mut [Real]) {
        let _ = out;
        unreachable!("{} has no robot-frame features", self.name())
    }
    /// The study's MPPI settings for this task.
    fn default_mppi(&self) -> MppiConfig;
    /// MPPI for this env's problem with `config`: its dynamics and a planning cost for
    /// `config.horizon`, set to the current instant.
    fn planner(&self, config: MppiConfig) -> Result<Mppi<Self::Dynamics, Self::Cost>, ConfigError>
    where
        Self: Sized,
    {
        let horizon = config.horizon;
        Mppi::new(config, self.dynamics(), self.planning_cost(horizon))
    }
}

/// Something that chooses the control for the current instant of an [`Env`]: MPPI, or
/// TransformerMPPI.
///
/// A policy is a [`Controller`] (`reset`, `command`, `solution`) that also knows how to
/// bring its planning problem to the env's current instant, so its methods need no
/// disambiguation: `mppi.reset(seed)`, `mppi.act(&env)`, `mppi.solution()`.
pub trait Policy<E: Env>: Controller {
    /// Brings the plan's problem to the env's current instant, plans, and returns the
    /// control to apply.
    fn act(&mut self, env: &E) -> Result<&[Real], StateError>;
}

impl<E: Env, W: WarmStart> Policy<E> for Mppi<E::Dynamics, E::Cost, W> {
    fn act(&mut self, env: &E) -> Result<&[Real], StateError> {
        env.update_planning_cost(self.cost_mut());
        self.command(env.state())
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
    /// The time of this step's decision: the whole [`Policy::act`] (features, cost
    /// update, proposal, planning).
    pub planning_time: Duration,
}

/// How an episode ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeOutcome {
    /// `success`, `collision` or `timeout`.
    pub termination: Termination,
    /// Steps executed.
    pub steps: usize,
    /// Sum of the stage costs of the executed steps.
    pub cost: f64,
    /// The time of each step's decision ([`Policy::act`] whole), in milliseconds.
    pub planning_ms: Vec<f64>,
}

impl EpisodeOutcome {
    /// Whether the episode succeeded.
    pub fn success(&self) -> bool {
        self.termination == Termination::Success
    }

    /// Whether the episode ended in a collision.
    pub fn collision(&self) -> bool {
        self.termination == Termination::Collision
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
    /// Asked after every step that leaves the episode running: `true` stops it there,
    /// its outcome's termination [`Termination::Running`] (a host's Ctrl-C, a time limit).
    fn stop(&mut self) -> bool {
        false
    }
}

/// Runs one episode of `env` with `policy` (already reset) to its end, or until an
/// observer asks it to stop ([`Observer::stop`]).
///
/// ```
/// use tmppi::Controller;
/// use tmppi_envs::episode::{Env, run_episode};
/// use tmppi_envs::nav2d::{NavConfig, NavEnv};
///
/// let mut env = NavEnv::new(NavConfig::default(), 1_000_000)?;
/// let mut mppi = env.planner(tmppi::MppiConfig { samples: 100, ..env.default_mppi() })?;
/// mppi.reset(1_000_000);
/// let outcome = run_episode(&mut env, &mut mppi, &mut [])?;
/// assert!(outcome.steps > 0 && outcome.steps <= env.step_budget());
/// assert_eq!(outcome.planning_ms.len(), outcome.steps);
/// # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
/// ```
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
        // The whole decision counts: a learned policy's features and proposal as well
        // as the planning step (and, for every policy, the cost update).
        let started = std::time::Instant::now();
        control.extend_from_slice(policy.act(env)?);
        let planning_time = started.elapsed();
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
        if result.termination != Termination::Running {
            break result.termination;
        }
        if observers.iter_mut().any(|o| o.stop()) {
            break Termination::Running;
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
