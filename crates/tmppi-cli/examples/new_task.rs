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
//! state, its stepping and its ending), and a [`Task`] (seeded episodes). Every job of
//! the tool is written against [`Task`], so this one, defined here and registered
//! nowhere, goes through the whole pipeline as the built-in tasks do: [`pipeline`]
//! collects MPPI's plans on its maps, trains a learned warm start on them, evaluates
//! it against MPPI on held-out maps and drives an episode with it, through the typed
//! jobs of [`tmppi_cli::jobs`] and a profile made in code. (Registering a task for the
//! command line is one line in `crates/tmppi-envs/src/registry.rs`; see `point.rs`.)
//!
//! `cargo run --release -p tmppi-cli --example new_task [-- DIR]` runs it at tiny sizes
//! (a minute on 2 cores) into DIR (default `runs/new-task`) and prints where each
//! stage's files went; `crates/tmppi-cli/tests/new_task.rs` runs it too.

use std::path::{Path, PathBuf};

use tmppi::noise::Stream;
use tmppi::{ControlBounds, Cost, Dynamics, MppiConfig, Num, Real, Stage};
use tmppi_cli::jobs::{CollectJob, EvalJob, RunJob, TrainJob};
use tmppi_envs::episode::{Env, StepResult, Termination};
use tmppi_envs::task::{MapView, Task, refuse};
use tmppi_envs::{COLLISION_PENALTY, EnvError};
use tmppi_learn::collect::CollectSettings;
use tmppi_learn::eval::EvalSettings;
use tmppi_learn::method::Method;
use tmppi_learn::model::Architecture;
use tmppi_learn::profile::{Profile, TaskProfile};
use tmppi_learn::train::TrainSettings;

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

/// One episode: at rest at the origin, facing +x. No obstacles (the default of
/// [`Env::obstacles`]).
struct ParkEnv {
    state: [Real; 4],
    cost: ParkCost,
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
    /// It has no options.
    type Options = serde_json::Map<String, serde_json::Value>;
    const NAME: &'static str = "park";

    fn new(_options: Self::Options) -> Result<Self, EnvError> {
        Ok(Self)
    }

    fn episode(&self, seed: u64, moving_obstacles: usize) -> Result<ParkEnv, EnvError> {
        refuse(Self::NAME, "moving_obstacles", moving_obstacles > 0)?;
        let mut rng = Stream::new(seed);
        let angle = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI) as Real;
        Ok(ParkEnv {
            state: [0.0; 4],
            cost: ParkCost {
                goal: [3.5 * angle.cos(), 3.5 * angle.sin()],
            },
            steps: 0,
        })
    }

    fn describe(&self) -> serde_json::Value {
        serde_json::json!({ "goal_radius_m": 3.5 })
    }

    fn map(&self) -> MapView {
        MapView {
            bounds: tmppi_envs::bounds::Bounds::square(HALF_SIZE),
            goal: None,
            lane: None,
        }
    }
}

/// The settings of every stage, at tiny sizes: a profile made in code, with a section
/// for this task (a profile file holds registered tasks only).
fn tiny_profile() -> Profile {
    let park = TaskProfile {
        collect: CollectSettings {
            maps: 6,
            samples: 128,
            maps_per_shard: 3,
            ..CollectSettings::default()
        },
        train: TrainSettings {
            architecture: Architecture::Mlp,
            d_model: 32,
            encoder_layers: 2,
            dropout: 0.0,
            batch_size: 64,
            learning_rate: 1e-3,
            epochs: 4,
            huber_delta: 0.0,
            ..TrainSettings::default()
        },
        eval: EvalSettings {
            episodes: 3,
            samples: vec![32],
            moving_obstacles: vec![0],
            ..EvalSettings::default()
        },
        teacher: None,
    };
    Profile {
        name: "tiny".into(),
        tasks: [(ParkTask::NAME.to_string(), park)].into(),
    }
}

/// What [`pipeline`] made, one folder per stage.
#[derive(Debug)]
pub struct Made {
    /// The dataset (`tmppi collect`'s files).
    pub data: PathBuf,
    /// The model (`tmppi train`'s).
    pub model: PathBuf,
    /// The evaluation (`tmppi eval`'s: CSVs, figures, report).
    pub evaluation: PathBuf,
    /// An episode driven by the learned warm start (`tmppi run --method
    /// TransformerMPPI+candidate`'s).
    pub episode: PathBuf,
}

/// Collect → train → evaluate → run for [`ParkTask`] into `dir`, through the typed
/// jobs. Each stage resumes or verifies what an earlier call left in its folder.
pub fn pipeline(dir: &Path) -> anyhow::Result<Made> {
    let profile = tiny_profile();
    let data = CollectJob {
        out: Some(dir.join("data")),
        ..CollectJob::default()
    }
    .run_task(ParkTask, &profile)?;
    let model = TrainJob {
        data: vec![data.clone()],
        out: Some(dir.join("model")),
        ..TrainJob::default()
    }
    .run_with(&profile)?;
    let evaluation = EvalJob {
        model: model.clone(),
        out: Some(dir.join("eval")),
        ..EvalJob::default()
    }
    .run_task(ParkTask, &profile)?;
    let episode = RunJob {
        method: Method::TransformerCandidate,
        model: Some(model.clone()),
        samples: Some(32),
        seed: 1_000_000,
        out: Some(dir.join("run")),
        ..RunJob::default()
    }
    .run_task(ParkTask)?;
    Ok(Made {
        data,
        model,
        evaluation,
        episode,
    })
}

fn main() -> anyhow::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "runs/new-task".into());
    let made = pipeline(Path::new(&dir))?;
    println!("{made:#?}");
    Ok(())
}
