//! A new task, written outside the crate: a unicycle that parks at a seeded goal.
//!
//! State x = [px, py, θ, v], control u = [a, ω] ∈ [−2, 2] m/s² × [−1.5, 1.5] rad/s;
//! forward Euler, dt = 0.1 s: p' = p + v (cos θ, sin θ) dt, θ' = θ + ω dt, v' = v + a dt.
//! Stage cost c(x) = ‖p − goal‖ + 0.2 |v|, plus the collision penalty off the 10 m
//! square. Success: within 0.3 m of the goal below 0.3 m/s, within 150 steps. Each
//! seed puts the goal somewhere else on a circle of 3.5 m.
//!
//! A task is three things: the [`Dynamics`] and the [`Cost`] (written once, for one
//! sample and for the SIMD lanes, against [`Num`]), an [`Env`] (one episode's true
//! state, its stepping and its ending), and a [`Task`] (seeded episodes). Every command
//! of the tool is written against [`Task`]; registering one in the tool is one line in
//! `crates/tmppi-envs/src/registry.rs` (see `point.rs`, the smallest registered task).
//!
//! `cargo run --release -p tmppi-envs --example new_task [-- SEEDS]` drives MPPI on
//! seeds 0..SEEDS (default 5) and prints each outcome.

use std::error::Error;

use tmppi::noise::Stream;
use tmppi::{ControlBounds, Controller, Cost, Dynamics, MppiConfig, Num, Real, Stage};
use tmppi_envs::episode::{Env, StepResult, Termination, run_episode};
use tmppi_envs::obstacles::{Obstacles, Placement};
use tmppi_envs::task::{MapView, Task, TaskOptions};
use tmppi_envs::{COLLISION_PENALTY, EnvError};

const DT: Real = 0.1;
const HALF_SIZE: Real = 5.0;

/// The unicycle.
#[derive(Clone, Copy)]
struct Unicycle;

impl Dynamics for Unicycle {
    fn state_dim(&self) -> usize {
        4
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(-2.0, 2.0), (-1.5, 1.5)])
    }
    #[inline(always)]
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        let (sin, cos) = x[2].sin_cos();
        // Constants on the right: `x * DT`, never `DT * x` (see docs/library.md).
        next[0] = x[0] + x[3] * cos * DT;
        next[1] = x[1] + x[3] * sin * DT;
        next[2] = x[2] + u[1] * DT;
        next[3] = x[3] + u[0] * DT;
    }
}

/// c(x) = ‖p − goal‖ + 0.2 |v|, plus the penalty off the map (a mask, not a branch).
#[derive(Clone, Copy)]
struct ParkCost {
    goal: [Real; 2],
}

impl Cost for ParkCost {
    #[inline(always)]
    fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
        let off = !(x[0].abs().lt(HALF_SIZE) & x[1].abs().lt(HALF_SIZE));
        let distance = ((x[0] - self.goal[0]).square() + (x[1] - self.goal[1]).square()).sqrt();
        let cost = distance + x[3].abs() * 0.2 + R::select(off, COLLISION_PENALTY, 0.0);
        Stage::with_collision(cost, off)
    }
}

/// One episode: at rest at the origin, facing +x.
struct ParkEnv {
    state: [Real; 4],
    cost: ParkCost,
    obstacles: Obstacles,
    steps: usize,
}

impl Env for ParkEnv {
    type Dynamics = Unicycle;
    type Cost = ParkCost;

    fn name(&self) -> &'static str {
        ParkTask::NAME
    }
    fn state(&self) -> &[Real] {
        &self.state
    }
    fn state_names(&self) -> &'static [&'static str] {
        &["px_m", "py_m", "heading_rad", "v_mps"]
    }
    fn control_names(&self) -> &'static [&'static str] {
        &["accel_mps2", "yaw_rate_radps"]
    }
    fn obstacles(&self) -> &Obstacles {
        &self.obstacles
    }
    fn steps(&self) -> usize {
        self.steps
    }
    fn step_budget(&self) -> usize {
        150
    }
    fn dynamics(&self) -> Unicycle {
        Unicycle
    }
    fn planning_cost(&self, _horizon: usize) -> ParkCost {
        self.cost
    }
    fn update_planning_cost(&self, _cost: &mut ParkCost) {}

    fn step(&mut self, control: &[Real]) -> StepResult {
        let mut u = [control[0], control[1]];
        Unicycle.control_bounds().clamp(&mut u);
        let mut next = [0.0; 4];
        Unicycle.step(&self.state, &u, 0, &mut next);
        self.state = next;
        self.steps += 1;
        let stage = self.cost.stage(&next, &u, 0);
        let [gx, gy] = self.cost.goal;
        let parked =
            ((next[0] - gx).powi(2) + (next[1] - gy).powi(2)).sqrt() < 0.3 && next[3].abs() < 0.3;
        let termination = if stage.collided {
            Termination::Collision
        } else if parked {
            Termination::Success
        } else if self.steps >= self.step_budget() {
            Termination::Timeout
        } else {
            Termination::Running
        };
        StepResult {
            stage_cost: stage.cost,
            termination,
        }
    }

    fn feature_dim(&self) -> usize {
        6
    }
    fn features(&self, out: &mut [Real]) {
        out[..4].copy_from_slice(&self.state);
        out[4..].copy_from_slice(&self.cost.goal);
    }
    fn default_mppi(&self) -> MppiConfig {
        MppiConfig {
            samples: 300,
            horizon: 20,
            noise_sigma: vec![1.0, 0.8],
            ..MppiConfig::default()
        }
    }
}

/// The task: the goal of seed s on a circle of 3.5 m, at an angle drawn from s.
struct ParkTask;

impl Task for ParkTask {
    type Env = ParkEnv;
    const NAME: &'static str = "park";

    fn from_options(options: &TaskOptions) -> Result<Self, EnvError> {
        TaskOptions::refuse(Self::NAME, "track", options.track.is_some())?;
        TaskOptions::refuse(Self::NAME, "moving_obstacles", options.moving_obstacles > 0)?;
        Ok(Self)
    }

    fn episode(&self, seed: u64, moving_obstacles: usize) -> Result<ParkEnv, EnvError> {
        let mut rng = Stream::new(seed);
        let angle = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI) as Real;
        let none = Placement {
            count: 0,
            radius: 0.0,
            region_half_size: HALF_SIZE,
            max_tries: 1,
            keep_clear: None,
        };
        Ok(ParkEnv {
            state: [0.0; 4],
            cost: ParkCost {
                goal: [3.5 * angle.cos(), 3.5 * angle.sin()],
            },
            obstacles: Obstacles::place(&none, moving_obstacles, HALF_SIZE, &mut rng)?,
            steps: 0,
        })
    }

    fn describe(&self) -> serde_json::Value {
        serde_json::json!({ "goal_radius_m": 3.5 })
    }

    fn map(&self) -> MapView {
        MapView {
            half_size: HALF_SIZE,
            goal: None,
            lane: None,
        }
    }
}

fn main() -> Result<(), Box<dyn Error + Send + Sync>> {
    let seeds: u64 = std::env::args().nth(1).map_or(Ok(5), |s| s.parse())?;
    let task = ParkTask::from_options(&TaskOptions::default())?;
    let mut successes = 0;
    for seed in 0..seeds {
        let mut env = task.episode(seed, 0)?;
        let mut mppi = env.planner(env.default_mppi())?;
        mppi.reset(seed);
        let outcome = run_episode(&mut env, &mut mppi, &mut [])?;
        successes += usize::from(outcome.success());
        println!(
            "seed {seed}: goal ({:+.2}, {:+.2}) m, {:?} after {} steps, cost {:.1}",
            env.cost.goal[0], env.cost.goal[1], outcome.termination, outcome.steps, outcome.cost
        );
    }
    println!("{successes} of {seeds} parked");
    Ok(())
}
