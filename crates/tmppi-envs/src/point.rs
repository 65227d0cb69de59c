//! A point mass reaching a goal: the smallest task, and the pattern for a new one.
//!
//! State x = [px, py, vx, vy], control u = [ax, ay] ∈ [−1, 1]² m/s²; forward Euler
//! with dt = 0.1 s. Stage cost c(x) = ‖p − goal‖ + 0.1 ‖v‖; leaving the 10 m square is
//! a collision. Success: within 0.2 m of the goal (3, 2), slower than 0.5 m/s, within
//! 100 steps. No obstacles. It is registered in [`crate::task`] by one line.

use serde::Serialize;
use tmppi::noise::Stream;
use tmppi::{ControlBounds, Cost, Dynamics, MppiConfig, Num, Real, Stage};

use crate::bounds::Bounds;
use crate::episode::{Env, StepResult, Termination};
use crate::obstacles::{Obstacles, Placement};
use crate::task::{MapView, Task, refuse};
use crate::{COLLISION_PENALTY, DT, EnvError};

/// Half the side of the map (m).
const HALF_SIZE: Real = 5.0;
/// The goal.
const GOAL: [Real; 2] = [3.0, 2.0];
/// Success within this distance of the goal (m) …
const TOLERANCE: Real = 0.2;
/// … and below this speed (m/s).
const SLOW: Real = 0.5;

/// The point mass.
#[derive(Debug, Clone, Copy, Default)]
pub struct PointDynamics;

impl Dynamics for PointDynamics {
    fn state_dim(&self) -> usize {
        4
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(-1.0, 1.0), (-1.0, 1.0)])
    }
    #[inline(always)]
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        next[0] = x[0] + x[2] * DT;
        next[1] = x[1] + x[3] * DT;
        next[2] = x[2] + u[0] * DT;
        next[3] = x[3] + u[1] * DT;
    }
}

/// c(x) = ‖p − goal‖ + 0.1 ‖v‖ + the collision penalty off the map.
#[derive(Debug, Clone, Copy, Default)]
pub struct PointCost;

impl Cost for PointCost {
    #[inline(always)]
    fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
        // "Not inside", so that NaN in either coordinate is off the map too.
        let off = !(x[0].abs().lt(HALF_SIZE) & x[1].abs().lt(HALF_SIZE));
        let distance = ((x[0] - GOAL[0]).square() + (x[1] - GOAL[1]).square()).sqrt();
        let speed = (x[2].square() + x[3].square()).sqrt();
        let penalty = R::select(off, COLLISION_PENALTY, 0.0);
        Stage::with_collision(distance + speed * 0.1 + penalty, off)
    }
}

/// One episode: the point at rest at the origin.
#[derive(Debug, Clone)]
pub struct PointEnv {
    state: [Real; 4],
    obstacles: Obstacles,
    steps: usize,
}

impl Env for PointEnv {
    type Dynamics = PointDynamics;
    type Cost = PointCost;

    fn name(&self) -> &'static str {
        PointTask::NAME
    }
    fn state(&self) -> &[Real] {
        &self.state
    }
    fn state_names(&self) -> &'static [&'static str] {
        &["px_m", "py_m", "vx_mps", "vy_mps"]
    }
    fn control_names(&self) -> &'static [&'static str] {
        &["ax_mps2", "ay_mps2"]
    }
    fn obstacles(&self) -> &Obstacles {
        &self.obstacles
    }
    fn steps(&self) -> usize {
        self.steps
    }
    fn step_budget(&self) -> usize {
        100
    }
    fn dynamics(&self) -> PointDynamics {
        PointDynamics
    }
    fn planning_cost(&self, _horizon: usize) -> PointCost {
        PointCost
    }
    fn update_planning_cost(&self, _cost: &mut PointCost) {}

    fn step(&mut self, control: &[Real]) -> StepResult {
        let mut u = [control[0], control[1]];
        PointDynamics.control_bounds().clamp(&mut u);
        let mut next = [0.0; 4];
        PointDynamics.step(&self.state, &u, 0, &mut next);
        self.state = next;
        self.steps += 1;
        let Stage {
            cost: stage_cost,
            collided: off,
        } = PointCost.stage(&next, &u, 0);
        let near = ((next[0] - GOAL[0]).powi(2) + (next[1] - GOAL[1]).powi(2)).sqrt() < TOLERANCE;
        let slow = (next[2] * next[2] + next[3] * next[3]).sqrt() < SLOW;
        let termination = if off {
            Termination::Collision
        } else if near && slow {
            Termination::Success
        } else if self.steps >= self.step_budget() {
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
        4
    }
    fn features(&self, out: &mut [Real]) {
        out.copy_from_slice(&self.state);
    }
    fn default_mppi(&self) -> MppiConfig {
        MppiConfig {
            samples: 200,
            horizon: 15,
            noise_sigma: vec![0.5, 0.5],
            ..MppiConfig::default()
        }
    }
}

/// The point-mass task.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PointTask;

/// The point task's options: none.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointOptions {}

impl Task for PointTask {
    type Env = PointEnv;
    type Options = PointOptions;
    const NAME: &'static str = "point";

    fn new(_options: PointOptions) -> Result<Self, EnvError> {
        Ok(Self)
    }

    fn episode(&self, _seed: u64, moving_obstacles: usize) -> Result<PointEnv, EnvError> {
        refuse(Self::NAME, "moving_obstacles", moving_obstacles > 0)?;
        let none = Placement {
            count: 0,
            radius: 0.0,
            region: Bounds::square(HALF_SIZE),
            max_tries: 1,
            keep_clear: None,
        };
        let obstacles = Obstacles::place(
            &none,
            moving_obstacles,
            Bounds::square(HALF_SIZE),
            &mut Stream::new(0),
            |_| true,
        )?;
        Ok(PointEnv {
            state: [0.0; 4],
            obstacles,
            steps: 0,
        })
    }

    fn describe(&self) -> serde_json::Value {
        serde_json::json!({ "goal": GOAL })
    }

    fn map(&self) -> MapView {
        MapView {
            bounds: Bounds::square(HALF_SIZE),
            goal: Some((GOAL, TOLERANCE)),
            lane: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::run_episode;
    use tmppi::Controller;
    use tmppi::Mppi;

    #[test]
    fn mppi_brings_the_point_to_the_goal() {
        let task = PointTask::new(PointOptions::default()).unwrap();
        let mut env = task.episode(0, 0).unwrap();
        let config = env.default_mppi();
        let mut mppi = Mppi::new(config, env.dynamics(), env.planning_cost(15)).unwrap();
        mppi.reset(1);
        let outcome = run_episode(&mut env, &mut mppi, &mut []).unwrap();
        assert!(outcome.success(), "{outcome:?}");
        assert!(task.episode(0, 1).is_err());
    }
}
