//! Navigation in 2D: a unicycle from (−9, −9) to (9, 9) among 15 discs of radius 1.
//!
//! State x = [px, py, θ], control u = [v, ω] with v ∈ [0, 2] m/s, ω ∈ [−1, 1] rad/s;
//! px' = px + v cos θ dt, py' = py + v sin θ dt, θ' = wrap(θ + ω dt), positions clamped
//! to the map [−10, 10]². Stage cost c(x) = ‖p − goal‖ + 10000 · collision(x), where a
//! collision is a point inside a disc or on/outside the map edge. Success: ‖p − goal‖ <
//! 0.5 within 150 steps.

use serde::{Deserialize, Serialize};
use tmppi::noise::{Stream, mix64};
use tmppi::{ControlBounds, Cost, Dynamics, MppiConfig, Num, Real, Stage};

use crate::bounds::Bounds;
use crate::episode::{Env, StepResult, Termination};
use crate::obstacles::{
    Obstacles, Placement, ReachableDiscs, distance, distance_to, predicted_hits,
};
use crate::task::{MapView, Task};
use crate::{COLLISION_PENALTY, DT, EnvError};

/// Half the side of the map (m).
pub const MAP_HALF_SIZE: Real = 10.0;
/// Start position.
pub const START: [Real; 2] = [-9.0, -9.0];
/// Start heading (facing the goal).
pub const START_HEADING: Real = std::f32::consts::FRAC_PI_4;
/// Goal position.
pub const GOAL: [Real; 2] = [9.0, 9.0];
/// The goal is reached within this distance (m).
pub const GOAL_TOLERANCE: Real = 0.5;
/// Step budget.
pub const STEP_BUDGET: usize = 150;
/// Number of obstacles.
pub const OBSTACLES: usize = 15;
/// Obstacle radius (m).
pub const OBSTACLE_RADIUS: Real = 1.0;
/// The speed limit (m/s): the upper bound of v.
pub const MAX_SPEED: Real = 2.0;
/// Feature size of the learned warm start: the state and the 15 obstacle centres.
pub const FEATURE_DIM: usize = 3 + 2 * OBSTACLES;
/// Obstacles in the robot-frame features.
pub const ROBOT_FRAME_OBSTACLES: usize = 8;
/// Length of the robot-frame feature vector: the goal (distance, bearing cos, sin) and
/// the nearest obstacles.
pub const ROBOT_FRAME_FEATURE_DIM: usize = 3 + 2 * ROBOT_FRAME_OBSTACLES;

/// Where the obstacles go.
pub const PLACEMENT: Placement = Placement {
    count: OBSTACLES,
    radius: OBSTACLE_RADIUS,
    region: Bounds::square(7.5),
    max_tries: 2000,
    keep_clear: None,
};

/// Options of the navigation task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct NavConfig {
    /// How many of the obstacles move (the first ones placed), 0..=15.
    pub moving_obstacles: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts (off: planning
    /// sees them where they are now, the study's setting).
    pub predict_motion: bool,
}

impl NavConfig {
    /// Checks the fields.
    pub fn validate(&self) -> Result<(), EnvError> {
        if self.moving_obstacles > OBSTACLES {
            return Err(EnvError::InvalidConfig {
                field: "moving_obstacles".into(),
                reason: format!("must be at most {OBSTACLES}, got {}", self.moving_obstacles),
            });
        }
        Ok(())
    }
}

/// The unicycle of the navigation task.
#[derive(Debug, Clone, Copy, Default)]
pub struct NavDynamics;

impl Dynamics for NavDynamics {
    fn state_dim(&self) -> usize {
        3
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(0.0, MAX_SPEED), (-1.0, 1.0)])
    }
    #[inline(always)]
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        let (s, c) = x[2].sin_cos();
        next[0] = (u[0] * c)
            .mul_add(DT, x[0])
            .clamp(-MAP_HALF_SIZE, MAP_HALF_SIZE);
        next[1] = (u[0] * s)
            .mul_add(DT, x[1])
            .clamp(-MAP_HALF_SIZE, MAP_HALF_SIZE);
        next[2] = u[1].mul_add(DT, x[2]).wrap_angle();
    }
}

/// Whether `p` collides: inside a disc, or on/outside the map edge (the analytic test).
pub fn collides(p: [Real; 2], obstacles: &Obstacles) -> bool {
    p[0].abs() >= MAP_HALF_SIZE || p[1].abs() >= MAP_HALF_SIZE || obstacles.contains(p)
}

/// The stage cost c(x) = ‖p − goal‖ + 10000 · collision, of one point or of lanes.
#[inline(always)]
pub fn stage_cost<R: Num>(px: R, py: R, collision: R::Mask) -> R {
    distance_to(px, py, GOAL) + R::select(collision, COLLISION_PENALTY, 0.0)
}

/// The planning cost: the analytic collision test of the spec on the discs a rollout
/// can reach (the static ones where they are now; with motion prediction, the moving
/// ones at their predicted positions) and the map edge.
#[derive(Debug, Clone)]
pub struct NavCost {
    discs: ReachableDiscs,
    radius: Real,
    /// (centre, velocity) of the moving discs, when they are predicted.
    predicted: Vec<([Real; 2], [Real; 2])>,
}

impl NavCost {
    /// The static discs within reach of the rollouts, tested exactly.
    pub fn discs(&self) -> &ReachableDiscs {
        &self.discs
    }

    /// Whether `p` collides at horizon step `t` ([`NavCost::collision`] of one point).
    #[inline]
    pub fn collides(&self, p: [Real; 2], t: usize) -> bool {
        self.collision(p[0], p[1], t)
    }

    /// Whether the points (px, py) collide at horizon step `t` (the state after control
    /// t): one point or lanes. A point beyond the rollouts' reach counts as a collision
    /// (see [`ReachableDiscs`]).
    #[inline(always)]
    pub fn collision<R: Num>(&self, px: R, py: R, t: usize) -> R::Mask {
        px.abs().ge(MAP_HALF_SIZE)
            | py.abs().ge(MAP_HALF_SIZE)
            | self.discs.hits(px, py, t)
            | predicted_hits(&self.predicted, self.radius, px, py, t)
    }
}

impl Cost for NavCost {
    #[inline(always)]
    fn stage<R: Num>(&self, x: &[R], _u: &[R], t: usize) -> Stage<R> {
        let hit = self.collision(x[0], x[1], t);
        Stage::with_collision(stage_cost(x[0], x[1], hit), hit)
    }
}

/// The navigation task's options.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavOptions {
    /// How many obstacles move (the first ones placed), as the files record it.
    pub moving_obstacles: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    pub predict_motion: bool,
}

/// The navigation task in the registry ([`crate::task`]).
#[derive(Debug, Clone)]
pub struct NavTask {
    options: NavOptions,
}

impl Task for NavTask {
    type Env = NavEnv;
    type Options = NavOptions;
    const NAME: &'static str = "nav2d";

    fn new(options: NavOptions) -> Result<Self, EnvError> {
        Ok(Self { options })
    }

    fn episode(&self, seed: u64, moving_obstacles: usize) -> Result<NavEnv, EnvError> {
        let config = NavConfig {
            moving_obstacles,
            predict_motion: self.options.predict_motion,
        };
        NavEnv::new(config, seed)
    }

    fn describe(&self) -> serde_json::Value {
        serde_json::json!(NavConfig {
            moving_obstacles: self.options.moving_obstacles,
            predict_motion: self.options.predict_motion,
        })
    }

    fn map(&self) -> MapView {
        MapView {
            bounds: Bounds::square(MAP_HALF_SIZE),
            goal: Some((GOAL, GOAL_TOLERANCE)),
            lane: None,
        }
    }
}

/// One navigation episode.
#[derive(Debug, Clone)]
pub struct NavEnv {
    config: NavConfig,
    state: [Real; 3],
    obstacles: Obstacles,
    steps: usize,
}

/// The obstacle-placement stream of an episode seed.
pub(crate) fn placement_stream(seed: u64) -> Stream {
    Stream::new(mix64(seed ^ 0x6F62_7374_6163_6C65))
}

impl NavEnv {
    /// The episode of `seed`: obstacles placed from it, the unicycle at the start.
    pub fn new(config: NavConfig, seed: u64) -> Result<Self, EnvError> {
        config.validate()?;
        let obstacles = Obstacles::place(
            &PLACEMENT,
            config.moving_obstacles,
            Bounds::square(MAP_HALF_SIZE),
            &mut placement_stream(seed),
            |_| true,
        )?;
        Ok(Self {
            config,
            state: [START[0], START[1], START_HEADING],
            obstacles,
            steps: 0,
        })
    }

    /// The options.
    pub fn config(&self) -> &NavConfig {
        &self.config
    }
}

impl Env for NavEnv {
    type Dynamics = NavDynamics;
    type Cost = NavCost;

    fn name(&self) -> &'static str {
        "nav2d"
    }
    fn state(&self) -> &[Real] {
        &self.state
    }
    fn state_names(&self) -> &'static [&'static str] {
        &["px_m", "py_m", "theta_rad"]
    }
    fn control_names(&self) -> &'static [&'static str] {
        &["v_mps", "omega_radps"]
    }
    fn obstacles(&self) -> &Obstacles {
        &self.obstacles
    }
    fn steps(&self) -> usize {
        self.steps
    }
    fn step_budget(&self) -> usize {
        STEP_BUDGET
    }
    fn dynamics(&self) -> NavDynamics {
        NavDynamics
    }

    fn planning_cost(&self, horizon: usize) -> NavCost {
        let mut cost = NavCost {
            discs: ReachableDiscs::new(OBSTACLE_RADIUS, OBSTACLES, horizon, MAX_SPEED),
            radius: OBSTACLE_RADIUS,
            predicted: Vec::with_capacity(OBSTACLES),
        };
        self.update_planning_cost(&mut cost);
        cost
    }

    fn update_planning_cost(&self, cost: &mut NavCost) {
        let o = &self.obstacles;
        let predicted = if self.config.predict_motion {
            o.moving()
        } else {
            0
        };
        let origin = [self.state[0], self.state[1]];
        let statics = o.centres()[predicted..].iter().copied();
        cost.discs.update(origin, statics);
        cost.predicted.clear();
        cost.predicted.extend(
            o.centres()[..predicted]
                .iter()
                .copied()
                .zip(o.velocities().iter().copied()),
        );
    }

    fn step(&mut self, control: &[Real]) -> StepResult {
        let mut u = [control[0], control[1]];
        NavDynamics.control_bounds().clamp(&mut u);
        let mut next = [0.0; 3];
        NavDynamics.step(&self.state, &u, 0, &mut next);
        self.state = next;
        self.obstacles.advance(DT);
        self.steps += 1;
        let p = [next[0], next[1]];
        let hit = collides(p, &self.obstacles);
        let termination = if hit {
            Termination::Collision
        } else if distance(p, GOAL) < GOAL_TOLERANCE {
            Termination::Success
        } else if self.steps >= STEP_BUDGET {
            Termination::Timeout
        } else {
            Termination::Running
        };
        StepResult {
            stage_cost: stage_cost(p[0], p[1], hit),
            termination,
        }
    }

    fn feature_dim(&self) -> usize {
        FEATURE_DIM
    }

    fn features(&self, out: &mut [Real]) {
        out[..3].copy_from_slice(&self.state);
        for (dst, c) in out[3..].chunks_exact_mut(2).zip(self.obstacles.centres()) {
            dst.copy_from_slice(c);
        }
    }

    fn robot_frame_feature_dim(&self) -> Option<usize> {
        Some(ROBOT_FRAME_FEATURE_DIM)
    }

    /// [goal distance, goal bearing cos, sin, then the `ROBOT_FRAME_OBSTACLES` nearest
    /// obstacle centres (forward, left) nearest first], all in the robot's frame.
    fn robot_frame_features(&self, out: &mut [Real]) {
        let (p, heading) = ([self.state[0], self.state[1]], self.state[2]);
        let goal = crate::episode::in_robot_frame(GOAL, p, heading);
        let distance = goal[0].hypot(goal[1]);
        out[0] = distance;
        out[1] = goal[0] / distance.max(1e-6);
        out[2] = goal[1] / distance.max(1e-6);
        crate::episode::nearest_in_robot_frame(self.obstacles.centres(), p, heading, &mut out[3..]);
    }

    fn default_mppi(&self) -> MppiConfig {
        MppiConfig {
            samples: 500,
            horizon: 20,
            ..MppiConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dynamics_match_a_hand_computed_step() {
        let mut next = [0.0; 3];
        NavDynamics.step(&[1.0, 2.0, 0.5], &[1.5, -0.8], 0, &mut next);
        let (px, py, th) = (
            1.0 + 1.5 * 0.5f32.cos() * 0.1,
            2.0 + 1.5 * 0.5f32.sin() * 0.1,
            0.5 - 0.08,
        );
        assert!((next[0] - px).abs() < 1e-6 && (next[1] - py).abs() < 1e-6);
        assert!((next[2] - th).abs() < 1e-6);
        // Positions clamp at the map edge; the heading wraps.
        NavDynamics.step(
            &[9.95, -9.95, -std::f32::consts::FRAC_PI_4],
            &[2.0, -1.0],
            0,
            &mut next,
        );
        assert_eq!(next[0], 10.0);
        assert_eq!(next[1], -10.0);
        NavDynamics.step(&[0.0, 0.0, 3.1], &[0.0, 1.0], 0, &mut next);
        assert!((next[2] - (3.2 - std::f32::consts::TAU)).abs() < 1e-5);
    }

    #[test]
    fn lanes_equal_the_scalar_step_and_cost() {
        let config = NavConfig {
            moving_obstacles: 4,
            predict_motion: true,
        };
        let env = NavEnv::new(config, 3).unwrap();
        let cost = env.planning_cost(20);
        let mut rng = Stream::new(1);
        let mut draw = |lo: f64, hi: f64| rng.uniform(lo, hi) as Real;
        let (mut states, mut controls) = (Vec::new(), Vec::new());
        for _ in 0..800 {
            states.extend([draw(-10.5, 10.5), draw(-10.5, 10.5), draw(-4.0, 4.0)]);
            controls.extend([draw(0.0, 2.0), draw(-1.0, 1.0)]);
        }
        for t in 0..20 {
            tmppi::check_lanes(&NavDynamics, &cost, &states, &controls, t).unwrap();
        }
    }

    /// The tolerance of the planner's collision test: it may call a free point blocked
    /// only this close to a boundary (m), and never a colliding point free.
    const TOLERANCE: Real = 0.02;

    #[test]
    fn the_planning_test_is_the_analytic_one_within_reach() {
        let mut rng = Stream::new(9);
        let mut near_boundary = 0;
        for seed in 0..40 {
            let mut env = NavEnv::new(NavConfig::default(), seed).unwrap();
            // Plan from somewhere on the map, so the rollouts can reach several discs.
            let centres = env.obstacles().centres().to_vec();
            let c = centres[seed as usize % OBSTACLES];
            env.state = [c[0] + 1.5, c[1] - 1.2, 0.0];
            let cost = env.planning_cost(20);
            let reach = cost.discs().reach();
            assert!(reach >= 20.0 * DT * MAX_SPEED);
            for _ in 0..20_000 {
                // Half the points near a disc's edge, the rest anywhere within reach.
                let p = if rng.uniform(0.0, 1.0) < 0.5 {
                    let d = centres[(rng.uniform(0.0, 15.0) as usize).min(14)];
                    let (r, a) = (rng.uniform(0.95, 1.05), rng.uniform(0.0, 6.3));
                    [d[0] + (r * a.cos()) as Real, d[1] + (r * a.sin()) as Real]
                } else {
                    let (r, a) = (rng.uniform(0.0, f64::from(reach)), rng.uniform(0.0, 6.3));
                    [
                        env.state[0] + (r * a.cos()) as Real,
                        env.state[1] + (r * a.sin()) as Real,
                    ]
                };
                // The last horizon step, whose reach is the whole of it.
                let last = 19;
                if distance(p, [env.state[0], env.state[1]]) > reach {
                    assert!(cost.collides(p, last), "{p:?} is beyond reach");
                    continue;
                }
                let truth = collides(p, env.obstacles());
                let planner = cost.collides(p, last);
                if truth {
                    assert!(
                        planner,
                        "seed {seed}: the planner misses the collision at {p:?}"
                    );
                } else if planner {
                    let nearest = centres
                        .iter()
                        .map(|&c| distance(c, p))
                        .fold(Real::INFINITY, Real::min);
                    let edge = MAP_HALF_SIZE - p[0].abs().max(p[1].abs());
                    assert!(
                        nearest - OBSTACLE_RADIUS <= TOLERANCE || edge <= TOLERANCE,
                        "seed {seed}: {p:?} is {} m from a disc and {edge} m from the edge",
                        nearest - OBSTACLE_RADIUS
                    );
                    near_boundary += 1;
                }
            }
        }
        // The margin is tiny: hardly any free point is called blocked.
        assert!(
            near_boundary < 100,
            "{near_boundary} free points called blocked"
        );
    }

    #[test]
    fn nan_points_and_the_map_edge_collide_in_the_planner() {
        let env = NavEnv::new(NavConfig::default(), 0).unwrap();
        let cost = env.planning_cost(20);
        assert!(cost.collides([Real::NAN, -9.0], 19));
        assert!(cost.collides([-9.0, Real::NAN], 19));
        assert!(cost.collides([-10.0, -9.0], 19));
        assert!(!cost.collides([-9.99, -9.0], 19));
        assert!(!cost.collides(START, 0));
        // Each step's reach: 0.2 m more per step at 2 m/s.
        let (d, t) = (0.2 * 5.0 - 0.01, 4);
        assert!(!cost.collides([START[0] + d, START[1]], t));
        assert!(cost.collides([START[0] + d + 0.02, START[1]], t));
    }

    #[test]
    fn motion_prediction_moves_the_predicted_discs() {
        let config = NavConfig {
            moving_obstacles: 3,
            predict_motion: true,
        };
        // The robot next to the first disc, so the rollouts reach it.
        let near_first = |config: NavConfig| {
            let mut env = NavEnv::new(config, 2).unwrap();
            let c = env.obstacles().centres()[0];
            env.state = [c[0] + 1.5, c[1], 0.0];
            (env.planning_cost(20), c, env.obstacles().velocities()[0])
        };
        let (cost, c, v) = near_first(config);
        let later = [c[0] + v[0] * 1.0, c[1] + v[1] * 1.0];
        assert!(cost.collides(later, 9));
        // 2 s ahead (0.2–1 m moved) it still covers its centre now; after 20 s (≥ 2 m)
        // it has left.
        assert!(cost.collides(c, 19));
        assert!(!cost.collides(c, 199));
        // Without prediction the planning cost sees it where it is now, at every step.
        let (still, _, _) = near_first(NavConfig {
            moving_obstacles: 3,
            predict_motion: false,
        });
        assert!(still.collides(c, 199));
    }

    #[test]
    fn stepping_scores_and_ends_episodes() {
        let mut env = NavEnv::new(NavConfig::default(), 0).unwrap();
        let r = env.step(&[1.0, 0.0]);
        let p = [env.state()[0], env.state()[1]];
        assert!((r.stage_cost - distance(p, GOAL)).abs() < 1e-5);
        assert_eq!(r.termination, Termination::Running);
        // Driving into the map edge is a collision.
        let mut env = NavEnv::new(NavConfig::default(), 0).unwrap();
        env.state = [-9.95, 0.0, std::f32::consts::PI];
        let r = env.step(&[2.0, 0.0]);
        assert_eq!(r.termination, Termination::Collision);
        assert!(r.stage_cost > COLLISION_PENALTY);
        // Next to the goal is a success.
        let mut env = NavEnv::new(NavConfig::default(), 0).unwrap();
        env.state = [8.7, 8.7, START_HEADING];
        assert_eq!(env.step(&[1.0, 0.0]).termination, Termination::Success);
        // Standing still runs out of time.
        let mut env = NavEnv::new(NavConfig::default(), 0).unwrap();
        let mut last = Termination::Running;
        for _ in 0..STEP_BUDGET {
            last = env.step(&[0.0, 0.0]).termination;
        }
        assert_eq!(last, Termination::Timeout);
    }

    #[test]
    fn robot_frame_features_are_the_goal_then_the_nearest_obstacles() {
        let env = NavEnv::new(NavConfig::default(), 1).unwrap();
        let mut f = vec![0.0; env.robot_frame_feature_dim().unwrap()];
        env.robot_frame_features(&mut f);
        assert_eq!(f.len(), 19);
        // At the start, heading π/4 straight at the goal: 18√2 m ahead, bearing 0.
        assert!((f[0] - 18.0 * 2f32.sqrt()).abs() < 1e-3, "{f:?}");
        assert!((f[1] - 1.0).abs() < 1e-5 && f[2].abs() < 1e-5, "{f:?}");
        // The obstacles come nearest first, and the nearest is the nearest centre.
        let d: Vec<f32> = f[3..].chunks_exact(2).map(|r| r[0].hypot(r[1])).collect();
        assert!(d.windows(2).all(|w| w[0] <= w[1]), "{d:?}");
        let nearest = env
            .obstacles()
            .centres()
            .iter()
            .map(|c| (c[0] - START[0]).hypot(c[1] - START[1]))
            .fold(f32::INFINITY, f32::min);
        assert!((d[0] - nearest).abs() < 1e-4);
    }

    #[test]
    fn features_are_state_then_obstacles() {
        let env = NavEnv::new(NavConfig::default(), 1).unwrap();
        let mut f = vec![0.0; env.feature_dim()];
        env.features(&mut f);
        assert_eq!(f.len(), 33);
        assert_eq!(&f[..3], env.state());
        assert_eq!(f[3], env.obstacles().centres()[0][0]);
        assert_eq!(f[32], env.obstacles().centres()[14][1]);
    }
}
