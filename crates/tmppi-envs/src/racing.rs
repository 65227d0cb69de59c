//! Autonomous racing: a kinematic bicycle laps a closed track among 50 discs.
//!
//! State x = [px, py, θ, v], control u = [a, δ] with a ∈ [−2, 2] m/s², δ ∈ [−0.25,
//! 0.25] rad; px' = px + v cos θ dt, py' = py + v sin θ dt, θ' = wrap(θ + v tan δ / L dt)
//! with wheelbase L = 1 m, v' = clamp(v + a dt, −8, 8), positions clamped to [−40, 40]².
//!
//! The reference of horizon step t is the centre-line point 3.0 + 0.85 (t + 1) m ahead
//! of the progress index (the nearest centre-line point, searched only up to 20 m ahead
//! so it never moves backwards). With r = (xr, yr, θr):
//! e_c = sin θr (px − xr) − cos θr (py − yr), e_l = −cos θr (px − xr) − sin θr (py − yr),
//! c = 2 e_c² + 3 e_l² + 2 (v − 8)² + 10000 · collision, a collision being a point
//! inside a disc or more than 2.6 m from the centre-line. Success: one lap (progress ≥
//! lap − 1.5 m) within 500 steps with no collision.
//!
//! The study also names a drift-angle indicator; a kinematic bicycle cannot drift, so
//! [`RacingConfig::heading_indicator`] offers a heading-error indicator instead
//! (|wrap(θ − θr)| > 45° costs 5000), off by default.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use serde::{Deserialize, Serialize};
use tmppi::fastmath::sin_cos;
use tmppi::{ControlBounds, Cost, Dynamics, Flags, MppiConfig, Num, Real, Stage};

use crate::episode::{Env, StepResult, Termination};
use crate::field::ClearanceField;
use crate::nav2d::placement_stream;
use crate::obstacles::{DISC_MARGIN, Obstacles, Placement, ReachableDiscs, predicted_hits};
use crate::task::{MapView, Task};
use crate::track::{LANE_HALF_WIDTH, MAP_HALF_SIZE, Track};
use crate::{COLLISION_PENALTY, DT, EnvError};

/// Wheelbase (m).
pub const WHEELBASE: Real = 1.0;
/// Steering limit (rad); the dynamics clamp δ to it.
pub const MAX_STEER: Real = 0.25;
/// Speed limit (m/s), also the reference speed.
pub const MAX_SPEED: Real = 8.0;
/// Step budget.
pub const STEP_BUDGET: usize = 500;
/// Number of obstacles.
pub const OBSTACLES: usize = 50;
/// Obstacle radius (m).
pub const OBSTACLE_RADIUS: Real = 0.8;
/// Distance of reference 1 minus the spacing of references (m): reference i lies
/// `REFERENCE_OFFSET + REFERENCE_SPACING · i` ahead.
pub const REFERENCE_OFFSET: Real = 3.0;
/// Spacing of the references (m).
pub const REFERENCE_SPACING: Real = 0.85;
/// How far ahead the progress index is searched (m).
pub const PROGRESS_WINDOW: Real = 20.0;
/// A lap counts when progress reaches the lap length minus this (m).
pub const LAP_TOLERANCE: Real = 1.5;
/// Centre-line points in the context vector.
pub const CONTEXT_POINTS: usize = 10;
/// Feature size: state, 50 obstacle centres, 10 centre-line points (x, y, θ).
pub const FEATURE_DIM: usize = 4 + 2 * OBSTACLES + 3 * CONTEXT_POINTS;
/// Obstacles in the robot-frame features.
pub const ROBOT_FRAME_OBSTACLES: usize = 8;
/// Length of the robot-frame feature vector: the speed, the lane ahead and the nearest
/// obstacles.
pub const ROBOT_FRAME_FEATURE_DIM: usize = 1 + 3 * CONTEXT_POINTS + 2 * ROBOT_FRAME_OBSTACLES;
/// Weight of the optional heading-error indicator.
pub const HEADING_PENALTY: Real = 5000.0;
/// Heading error beyond which the indicator fires (rad).
pub const HEADING_LIMIT: Real = std::f32::consts::FRAC_PI_4;

/// Options of the racing task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RacingConfig {
    /// How many of the obstacles move (the first ones placed), 0..=50.
    pub moving_obstacles: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    pub predict_motion: bool,
    /// Add the heading-error indicator (5000 when |wrap(θ − θr)| > 45°) to the cost.
    pub heading_indicator: bool,
}

impl RacingConfig {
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

/// A track with its lane's clearance field, built once and shared by every episode on
/// it.
#[derive(Debug)]
pub struct Circuit {
    track: Track,
    /// 2.6 m minus the distance to the centre-line, clamped (see [`crate::field`]). It
    /// covers the map and a cell beyond, so positions clamped to the map edge are on it.
    lane: ClearanceField,
}

impl Circuit {
    /// Builds the lane's clearance field of `track`: the union of the capsules of
    /// half-width 2.6 m around its segments.
    pub fn new(track: Track) -> Self {
        let points = track.points();
        let segments = (0..points.len()).map(|i| {
            let (a, b) = (points[i], points[(i + 1) % points.len()]);
            ([a[0], a[1]], [b[0], b[1]])
        });
        let half_size = MAP_HALF_SIZE + crate::field::CELL;
        let lane = ClearanceField::of_capsules(half_size, LANE_HALF_WIDTH, segments);
        Self { track, lane }
    }

    /// The built-in track's circuit, built once per process and shared (its lane field
    /// is the costliest part of a racing episode to build, and the largest to hold).
    pub fn builtin() -> Arc<Self> {
        static BUILTIN: OnceLock<Arc<Circuit>> = OnceLock::new();
        BUILTIN
            .get_or_init(|| Arc::new(Self::new(Track::builtin())))
            .clone()
    }

    /// The lane's clearance field, the planner's lane test.
    pub fn lane(&self) -> &ClearanceField {
        &self.lane
    }

    /// The track.
    pub fn track(&self) -> &Track {
        &self.track
    }

    /// Whether `p` is off the lane (exact distance to the centre-line).
    pub fn off_lane(&self, p: [Real; 2]) -> bool {
        self.track.distance_to_centreline(p) > LANE_HALF_WIDTH
    }

    /// The start pose: the first centre-line point, heading along the track.
    pub fn start(&self) -> [Real; 3] {
        self.track.point(0)
    }

    /// Obstacle placement on this circuit: the start point kept clear.
    pub fn placement(&self) -> Placement {
        let s = self.start();
        Placement {
            count: OBSTACLES,
            radius: OBSTACLE_RADIUS,
            region_half_size: 35.0,
            max_tries: 4000,
            keep_clear: Some([s[0], s[1]]),
        }
    }
}

/// The kinematic bicycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct RacingDynamics;

impl Dynamics for RacingDynamics {
    fn state_dim(&self) -> usize {
        4
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(-2.0, 2.0), (-MAX_STEER, MAX_STEER)])
    }
    /// The steering angle is limited to ±[`MAX_STEER`] (as the control bounds are), so
    /// tan δ is its Taylor series to δ⁹ (error below 3·10⁻⁹).
    #[inline(always)]
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        let (th, v) = (x[2], x[3]);
        let (s, c) = th.sin_cos();
        let d = u[1].clamp(-MAX_STEER, MAX_STEER);
        let d2 = d * d;
        let series = d2
            .mul_add(62.0 / 2835.0, 17.0 / 315.0)
            .mul_add(d2, 2.0 / 15.0)
            .mul_add(d2, 1.0 / 3.0);
        let tan = (d * d2).mul_add(series, d);
        next[0] = (v * c)
            .mul_add(DT, x[0])
            .clamp(-MAP_HALF_SIZE, MAP_HALF_SIZE);
        next[1] = (v * s)
            .mul_add(DT, x[1])
            .clamp(-MAP_HALF_SIZE, MAP_HALF_SIZE);
        next[2] = (v * tan).mul_add(DT / WHEELBASE, th).wrap_angle();
        next[3] = u[0].mul_add(DT, v).clamp(-MAX_SPEED, MAX_SPEED);
    }
}

/// A reference pose with its heading's sine and cosine, computed once per planning step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Frame {
    x: Real,
    y: Real,
    heading: Real,
    sin: Real,
    cos: Real,
}

impl Frame {
    #[inline(always)]
    fn new(r: [Real; 3]) -> Self {
        let (sin, cos) = sin_cos(r[2]);
        Self {
            x: r[0],
            y: r[1],
            heading: r[2],
            sin,
            cos,
        }
    }

    /// The contouring/lag stage cost of state (px, py, θ, v), without collisions: one
    /// state or lanes.
    #[inline(always)]
    fn tracking_cost<R: Num>(&self, [px, py, th, v]: [R; 4], heading_indicator: bool) -> R {
        let (dx, dy) = (px - self.x, py - self.y);
        let contouring = dx.mul_add(self.sin, dy * -self.cos);
        let lag = dx.mul_add(-self.cos, dy * -self.sin);
        let speed = v - MAX_SPEED;
        let cost =
            (contouring * 2.0).mul_add(contouring, (lag * 3.0).mul_add(lag, speed * 2.0 * speed));
        let penalty = if heading_indicator {
            let off_heading = (th - self.heading).wrap_angle().abs().gt(HEADING_LIMIT);
            R::select(off_heading, HEADING_PENALTY, 0.0)
        } else {
            R::splat(0.0)
        };
        cost + penalty
    }
}

/// The contouring/lag stage cost of `x` against reference `r`, without collisions.
#[inline]
pub fn tracking_cost(x: &[Real], r: [Real; 3], heading_indicator: bool) -> Real {
    Frame::new(r).tracking_cost([x[0], x[1], x[2], x[3]], heading_indicator)
}

/// The planning cost: references for the horizon; the lane from the circuit's clearance
/// field; the static discs that a rollout can reach and that touch the lane, tested
/// exactly (a point inside a disc that does not touch the lane is off the lane anyway);
/// with motion prediction, the moving discs at their predicted positions.
#[derive(Debug, Clone)]
pub struct RacingCost {
    circuit: Arc<Circuit>,
    references: Vec<[Real; 3]>,
    frames: Vec<Frame>,
    discs: ReachableDiscs,
    predicted: Vec<([Real; 2], [Real; 2])>,
    heading_indicator: bool,
}

impl RacingCost {
    /// The reference of horizon step t (reference t + 1).
    pub fn references(&self) -> &[[Real; 3]] {
        &self.references
    }

    /// The static discs tested in the rollouts.
    pub fn discs(&self) -> &ReachableDiscs {
        &self.discs
    }

    /// The circuit, whose lane field the cost tests.
    pub fn circuit(&self) -> &Circuit {
        &self.circuit
    }

    /// Whether `p` collides at horizon step `t` ([`RacingCost::collision`] of one point).
    #[inline]
    pub fn collides(&self, p: [Real; 2], t: usize) -> bool {
        self.collision(p[0], p[1], t)
    }

    /// Whether the points (px, py) collide at horizon step `t` in the planner's view:
    /// one point or lanes. A point beyond the rollouts' reach counts as a collision (see
    /// [`ReachableDiscs`]).
    #[inline(always)]
    pub fn collision<R: Num>(&self, px: R, py: R, t: usize) -> R::Mask {
        // The lane field's test is lane code (a table lookup); a point is a broadcast.
        let off_lane = self
            .circuit
            .lane
            .blocked_lanes(px.to_lanes(), py.to_lanes());
        R::Mask::from_mask(off_lane)
            | self.discs.hits(px, py, t)
            | predicted_hits(&self.predicted, OBSTACLE_RADIUS, px, py, t)
    }

    /// The reference frame of horizon step t (the last one beyond the horizon).
    #[inline(always)]
    fn frame(&self, t: usize) -> &Frame {
        &self.frames[t.min(self.frames.len() - 1)]
    }
}

impl Cost for RacingCost {
    #[inline(always)]
    fn stage<R: Num>(&self, x: &[R], _u: &[R], t: usize) -> Stage<R> {
        let hit = self.collision(x[0], x[1], t);
        let tracking = self
            .frame(t)
            .tracking_cost([x[0], x[1], x[2], x[3]], self.heading_indicator);
        Stage::with_collision(tracking + R::select(hit, COLLISION_PENALTY, 0.0), hit)
    }
}

/// The racing task in the registry ([`crate::task`]): the built-in track or a track
/// file, its lane field built once for every episode.
#[derive(Debug, Clone)]
pub struct RacingTask {
    options: RacingOptions,
    circuit: Arc<Circuit>,
    source: String,
    /// The SHA-256 of the track file (none for the built-in track): what the task is
    /// recorded by, so that an edited file is never taken for the one a result used.
    track_sha256: Option<String>,
}

/// The racing task's options.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RacingOptions {
    /// How many obstacles move (the first ones placed), as the files record it.
    pub moving_obstacles: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    pub predict_motion: bool,
    /// A track CSV (`x_m,y_m,w_tr_right_m,w_tr_left_m`) instead of the built-in track.
    pub track: Option<PathBuf>,
    /// The track file's scale (1 when absent; needs `track`).
    pub track_scale: Option<Real>,
    /// The heading-error indicator in the cost.
    pub heading_indicator: bool,
}

impl Task for RacingTask {
    type Env = RacingEnv;
    type Options = RacingOptions;
    const NAME: &'static str = "racing";

    fn new(options: RacingOptions) -> Result<Self, EnvError> {
        let (circuit, source, track_sha256) = match (&options.track, options.track_scale) {
            (Some(path), scale) => {
                let text = crate::track::read_csv_file(path)?;
                let source = path.display().to_string();
                let track = Track::from_csv_str(&text, scale.unwrap_or(1.0), &source)?;
                let sha256 = crate::program::sha256_hex(text.as_bytes());
                (Arc::new(Circuit::new(track)), source, Some(sha256))
            }
            (None, Some(_)) => {
                return Err(EnvError::InvalidConfig {
                    field: "track_scale".into(),
                    reason: "it scales a track, and no track is given".into(),
                });
            }
            (None, None) => (Circuit::builtin(), "built-in".to_string(), None),
        };
        Ok(Self {
            options,
            circuit,
            source,
            track_sha256,
        })
    }

    fn episode(&self, seed: u64, moving_obstacles: usize) -> Result<RacingEnv, EnvError> {
        let config = RacingConfig {
            moving_obstacles,
            predict_motion: self.options.predict_motion,
            heading_indicator: self.options.heading_indicator,
        };
        RacingEnv::new(config, self.circuit.clone(), seed)
    }

    fn describe(&self) -> serde_json::Value {
        let track = self.circuit.track();
        let mut description = serde_json::json!({
            "moving_obstacles": self.options.moving_obstacles,
            "predict_motion": self.options.predict_motion,
            "heading_indicator": self.options.heading_indicator,
            "track": {
                "source": self.source,
                "length_m": track.length(),
                "points": track.len(),
            },
        });
        // A track file by its content and scale (the built-in track's description is
        // the study's, unchanged).
        if let Some(sha256) = &self.track_sha256 {
            description["track"]["sha256"] = sha256.clone().into();
            description["track"]["scale"] = self.options.track_scale.unwrap_or(1.0).into();
        }
        description
    }

    fn map(&self) -> MapView {
        MapView {
            half_size: MAP_HALF_SIZE,
            goal: None,
            lane: Some((self.circuit.track().points().to_vec(), LANE_HALF_WIDTH)),
        }
    }
}

/// One racing episode.
#[derive(Debug, Clone)]
pub struct RacingEnv {
    config: RacingConfig,
    circuit: Arc<Circuit>,
    state: [Real; 4],
    obstacles: Obstacles,
    steps: usize,
    progress_index: usize,
    /// Distance driven along the centre-line (m), never decreasing.
    progress: Real,
    /// Per obstacle, whether its disc touches the lane (kept up to date as it moves).
    touches_lane: Vec<bool>,
}

impl RacingEnv {
    /// The episode of `seed` on `circuit`: obstacles placed from seed + 1000.
    pub fn new(config: RacingConfig, circuit: Arc<Circuit>, seed: u64) -> Result<Self, EnvError> {
        config.validate()?;
        let obstacles = Obstacles::place(
            &circuit.placement(),
            config.moving_obstacles,
            MAP_HALF_SIZE,
            &mut placement_stream(seed.wrapping_add(1000)),
        )?;
        let s = circuit.start();
        let mut env = Self {
            config,
            state: [s[0], s[1], s[2], 0.0],
            obstacles,
            steps: 0,
            progress_index: 0,
            progress: 0.0,
            circuit,
            touches_lane: Vec::with_capacity(OBSTACLES),
        };
        let count = env.obstacles.centres().len();
        env.touches_lane = (0..count).map(|i| env.disc_touches_lane(i)).collect();
        Ok(env)
    }

    /// Whether disc `i` reaches onto the lane (exact distance of its centre to the
    /// centre-line, with the planner's disc margin).
    fn disc_touches_lane(&self, i: usize) -> bool {
        let c = self.obstacles.centres()[i];
        let d = self.circuit.track().distance_to_centreline(c);
        d <= LANE_HALF_WIDTH + self.obstacles.radius() + DISC_MARGIN
    }

    /// The circuit.
    pub fn circuit(&self) -> &Circuit {
        &self.circuit
    }

    /// Index of the nearest centre-line point (the progress index).
    pub fn progress_index(&self) -> usize {
        self.progress_index
    }

    /// Distance driven along the centre-line (m).
    pub fn progress(&self) -> Real {
        self.progress
    }

    /// Reference `i` (i ≥ 1): the centre-line point 3.0 + 0.85 i m ahead of the progress
    /// index.
    pub fn reference(&self, i: usize) -> [Real; 3] {
        let track = self.circuit.track();
        let ahead = track.index_offset(REFERENCE_OFFSET + REFERENCE_SPACING * i as Real);
        track.point(self.progress_index + ahead)
    }

    /// Whether `p` collides (the analytic test: inside a disc or off the lane).
    pub fn collides(&self, p: [Real; 2]) -> bool {
        self.obstacles.contains(p) || self.circuit.off_lane(p)
    }
}

impl Env for RacingEnv {
    type Dynamics = RacingDynamics;
    type Cost = RacingCost;

    fn name(&self) -> &'static str {
        "racing"
    }
    fn state(&self) -> &[Real] {
        &self.state
    }
    fn state_names(&self) -> &'static [&'static str] {
        &["px_m", "py_m", "theta_rad", "v_mps"]
    }
    fn control_names(&self) -> &'static [&'static str] {
        &["accel_mps2", "steer_rad"]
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
    fn dynamics(&self) -> RacingDynamics {
        RacingDynamics
    }

    fn planning_cost(&self, horizon: usize) -> RacingCost {
        let mut cost = RacingCost {
            circuit: self.circuit.clone(),
            references: vec![[0.0; 3]; horizon.max(1)],
            frames: vec![Frame::default(); horizon.max(1)],
            discs: ReachableDiscs::new(OBSTACLE_RADIUS, OBSTACLES, horizon, MAX_SPEED),
            predicted: Vec::with_capacity(OBSTACLES),
            heading_indicator: self.config.heading_indicator,
        };
        self.update_planning_cost(&mut cost);
        cost
    }

    fn update_planning_cost(&self, cost: &mut RacingCost) {
        for (t, (r, frame)) in cost.references.iter_mut().zip(&mut cost.frames).enumerate() {
            *r = self.reference(t + 1);
            *frame = Frame::new(*r);
        }
        let o = &self.obstacles;
        let predicted = if self.config.predict_motion {
            o.moving()
        } else {
            0
        };
        // A disc that does not touch the lane holds only points off it: left out.
        let statics = (o.centres().iter().zip(&self.touches_lane))
            .skip(predicted)
            .filter_map(|(&c, &touches)| touches.then_some(c));
        let origin = [self.state[0], self.state[1]];
        cost.discs.update(origin, statics);
        cost.predicted.clear();
        cost.predicted.extend(
            o.centres()[..predicted]
                .iter()
                .copied()
                .zip(o.velocities().iter().copied()),
        );
        cost.heading_indicator = self.config.heading_indicator;
    }

    fn step(&mut self, control: &[Real]) -> StepResult {
        let mut u = [control[0], control[1]];
        RacingDynamics.control_bounds().clamp(&mut u);
        let mut next = [0.0; 4];
        RacingDynamics.step(&self.state, &u, 0, &mut next);
        self.state = next;
        self.obstacles.advance(DT);
        for i in 0..self.obstacles.moving() {
            self.touches_lane[i] = self.disc_touches_lane(i);
        }
        self.steps += 1;

        let track = self.circuit.track();
        let p = [next[0], next[1]];
        let window = track.index_offset(PROGRESS_WINDOW);
        let nearest = track.nearest_ahead(p, self.progress_index, window);
        let advanced = (nearest + track.len() - self.progress_index) % track.len();
        self.progress += advanced as Real * track.spacing();
        self.progress_index = nearest;

        let hit = self.collides(p);
        let stage = tracking_cost(&next, self.reference(1), self.config.heading_indicator)
            + if hit { COLLISION_PENALTY } else { 0.0 };
        let termination = if hit {
            Termination::Collision
        } else if self.progress >= track.length() - LAP_TOLERANCE {
            Termination::Success
        } else if self.steps >= STEP_BUDGET {
            Termination::Timeout
        } else {
            Termination::Running
        };
        StepResult {
            stage_cost: stage,
            termination,
        }
    }

    fn feature_dim(&self) -> usize {
        FEATURE_DIM
    }

    fn features(&self, out: &mut [Real]) {
        out[..4].copy_from_slice(&self.state);
        let obstacles_end = 4 + 2 * OBSTACLES;
        for (dst, c) in out[4..obstacles_end]
            .chunks_exact_mut(2)
            .zip(self.obstacles.centres())
        {
            dst.copy_from_slice(c);
        }
        let track = self.circuit.track();
        for (i, dst) in out[obstacles_end..].chunks_exact_mut(3).enumerate() {
            dst.copy_from_slice(&track.point(self.progress_index + i));
        }
    }

    fn robot_frame_feature_dim(&self) -> Option<usize> {
        Some(ROBOT_FRAME_FEATURE_DIM)
    }

    /// [speed, the `CONTEXT_POINTS` lane points ahead (forward, left, heading relative
    /// to the car's, wrapped to ±π), the `ROBOT_FRAME_OBSTACLES` nearest obstacle
    /// centres (forward, left) nearest first], all in the car's frame.
    fn robot_frame_features(&self, out: &mut [Real]) {
        let (p, heading) = ([self.state[0], self.state[1]], self.state[2]);
        out[0] = self.state[3];
        let lane_end = 1 + 3 * CONTEXT_POINTS;
        let track = self.circuit.track();
        for (i, dst) in out[1..lane_end].chunks_exact_mut(3).enumerate() {
            let q = track.point(self.progress_index + i);
            let r = crate::episode::in_robot_frame([q[0], q[1]], p, heading);
            let turn = (q[2] - heading + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU)
                - std::f32::consts::PI;
            dst.copy_from_slice(&[r[0], r[1], turn]);
        }
        crate::episode::nearest_in_robot_frame(
            self.obstacles.centres(),
            p,
            heading,
            &mut out[lane_end..],
        );
    }

    fn default_mppi(&self) -> MppiConfig {
        MppiConfig {
            samples: 10_000,
            horizon: 25,
            chunk_size: 256,
            ..MppiConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obstacles::distance;
    use tmppi::noise::Stream;

    fn circuit() -> Arc<Circuit> {
        Circuit::builtin()
    }

    #[test]
    fn dynamics_match_a_hand_computed_step() {
        let mut next = [0.0; 4];
        RacingDynamics.step(&[1.0, 2.0, 0.3, 5.0], &[1.0, 0.2], 0, &mut next);
        assert!((next[0] - (1.0 + 5.0 * 0.3f32.cos() * 0.1)).abs() < 1e-6);
        assert!((next[1] - (2.0 + 5.0 * 0.3f32.sin() * 0.1)).abs() < 1e-6);
        assert!((next[2] - (0.3 + 5.0 * 0.2f32.tan() * 0.1)).abs() < 1e-6);
        assert!((next[3] - 5.1).abs() < 1e-6);
        for i in -25..=25 {
            let delta = i as Real * 0.01;
            RacingDynamics.step(&[1.0, 2.0, 0.3, 5.0], &[0.0, delta], 0, &mut next);
            let exact = 0.3 + 5.0 * f64::from(delta).tan() * 0.1;
            assert!((f64::from(next[2]) - exact).abs() < 1e-6, "δ = {delta}");
        }
        // Steering beyond the limit is clamped to it.
        let mut limited = [0.0; 4];
        RacingDynamics.step(&[1.0, 2.0, 0.3, 5.0], &[0.0, 0.4], 0, &mut next);
        RacingDynamics.step(&[1.0, 2.0, 0.3, 5.0], &[0.0, MAX_STEER], 0, &mut limited);
        assert_eq!(next, limited);
        RacingDynamics.step(&[39.9, 0.0, 0.0, 8.0], &[2.0, 0.0], 0, &mut next);
        assert_eq!(next[0], 40.0);
        assert_eq!(next[3], 8.0);
    }

    #[test]
    fn lanes_equal_the_scalar_step_and_cost() {
        let config = RacingConfig {
            moving_obstacles: 10,
            predict_motion: true,
            heading_indicator: true,
        };
        let env = RacingEnv::new(config, circuit(), 2).unwrap();
        let cost = env.planning_cost(25);
        let mut rng = Stream::new(4);
        let mut draw = |lo: f64, hi: f64| rng.uniform(lo, hi) as Real;
        let s: Vec<f64> = env.state().iter().map(|&x| f64::from(x)).collect();
        let (mut states, mut controls) = (Vec::new(), Vec::new());
        for _ in 0..640 {
            states.extend([
                draw(s[0] - 15.0, s[0] + 15.0),
                draw(s[1] - 15.0, s[1] + 15.0),
                draw(-4.0, 4.0),
                draw(-9.0, 9.0),
            ]);
            controls.extend([draw(-2.0, 2.0), draw(-0.25, 0.25)]);
        }
        for t in 0..25 {
            tmppi::check_lanes(&RacingDynamics, &cost, &states, &controls, t).unwrap();
        }
    }

    #[test]
    fn tracking_cost_by_hand() {
        // Reference heading +x at the origin: contouring error is −dy, lag error −dx.
        let c = tracking_cost(&[-1.0, 0.5, 0.0, 6.0], [0.0, 0.0, 0.0], false);
        assert!((c - (2.0 * 0.25 + 3.0 * 1.0 + 2.0 * 4.0)).abs() < 1e-5);
        let turned = tracking_cost(&[0.0, 0.0, 1.0, 8.0], [0.0, 0.0, 0.0], true);
        assert_eq!(turned, HEADING_PENALTY);
    }

    /// The tolerance of the planner's collision test: it may call a free point blocked
    /// only this close to a boundary (m), and never a colliding point free.
    const TOLERANCE: Real = 0.02;

    #[test]
    fn the_planning_test_is_the_analytic_one_within_reach() {
        let circuit = circuit();
        let track = circuit.track();
        let mut rng = Stream::new(3);
        let (mut on_lane, mut in_disc, mut near_boundary) = (0, 0, 0);
        for seed in 0..12 {
            let mut env = RacingEnv::new(RacingConfig::default(), circuit.clone(), seed).unwrap();
            // The car somewhere along the lap.
            let s = track.point(seed as usize * track.len() / 12);
            env.state = [s[0], s[1], s[2], 8.0];
            let cost = env.planning_cost(25);
            let centres = env.obstacles().centres().to_vec();
            for _ in 0..25_000 {
                // A third near the lane's edges, a third near a disc's edge, the rest
                // anywhere within reach.
                let kind = rng.uniform(0.0, 3.0);
                let p = if kind < 1.0 {
                    let q = track.point(rng.uniform(0.0, track.len() as f64) as usize);
                    let side = if rng.uniform(0.0, 1.0) < 0.5 {
                        1.0
                    } else {
                        -1.0
                    };
                    let r = side * (2.6 + rng.uniform(-0.05, 0.05)) as Real;
                    [q[0] - r * q[2].sin(), q[1] + r * q[2].cos()]
                } else if kind < 2.0 {
                    let d = centres[(rng.uniform(0.0, 50.0) as usize).min(49)];
                    let (r, a) = (rng.uniform(0.75, 0.85), rng.uniform(0.0, 6.3));
                    [d[0] + (r * a.cos()) as Real, d[1] + (r * a.sin()) as Real]
                } else {
                    let (r, a) = (rng.uniform(0.0, 20.0), rng.uniform(0.0, 6.3));
                    [s[0] + (r * a.cos()) as Real, s[1] + (r * a.sin()) as Real]
                };
                // The last horizon step, whose reach is the whole of it.
                let last = 24;
                if distance(p, [s[0], s[1]]) > cost.discs().reach() {
                    assert!(cost.collides(p, last), "{p:?} is beyond reach");
                    continue;
                }
                let truth = env.collides(p);
                let planner = cost.collides(p, last);
                let lane_edge = (track.distance_to_centreline(p) - LANE_HALF_WIDTH).abs();
                let disc_edge = centres
                    .iter()
                    .map(|&c| (distance(c, p) - OBSTACLE_RADIUS).abs())
                    .fold(Real::INFINITY, Real::min);
                if truth {
                    assert!(
                        planner,
                        "seed {seed}: the planner misses the collision at {p:?}"
                    );
                } else if planner {
                    assert!(
                        lane_edge.min(disc_edge) <= TOLERANCE,
                        "seed {seed}: {p:?} is blocked {lane_edge} m from the lane's edge and \
                         {disc_edge} m from a disc's"
                    );
                    near_boundary += 1;
                }
                on_lane += usize::from(!truth && lane_edge < 0.05);
                in_disc += usize::from(truth && disc_edge < 0.05);
            }
        }
        assert!(on_lane > 10_000 && in_disc > 1_000, "{on_lane} {in_disc}");
        // Free points near an edge are blocked only within the margin: a small share.
        assert!(near_boundary < on_lane / 4, "{near_boundary} of {on_lane}");
    }

    #[test]
    fn the_reference_moves_monotonically_along_a_lap() {
        let circuit = circuit();
        let mut env = RacingEnv::new(RacingConfig::default(), circuit.clone(), 0).unwrap();
        let no_discs = Placement {
            count: 0,
            ..circuit.placement()
        };
        env.obstacles = Obstacles::place(&no_discs, 0, MAP_HALF_SIZE, &mut Stream::new(0)).unwrap();
        let track = circuit.track();
        let mut last_progress = 0.0;
        // Drive the centre-line by teleporting along it, 1 m a step (the budget of 500
        // steps covers a lap).
        for k in 1..track.length() as usize {
            let p = track.point(track.index_offset(k as Real));
            env.state = [p[0], p[1], p[2], 8.0];
            let before = env.reference(1);
            let r = env.step(&[0.0, 0.0]);
            assert!(env.progress() >= last_progress);
            last_progress = env.progress();
            let after = env.reference(1);
            let moved = distance([before[0], before[1]], [after[0], after[1]]);
            // Each step moves the car 1 m (teleport) + 0.8 m (driving at 8 m/s).
            assert!(moved < 2.0, "reference jumped {moved} m");
            if r.termination == Termination::Success {
                assert!(env.progress() >= track.length() - LAP_TOLERANCE);
                return;
            }
            assert_eq!(r.termination, Termination::Running);
        }
        panic!("the lap never completed; progress {last_progress}");
    }

    #[test]
    fn obstacles_are_seeded_and_keep_the_start_clear() {
        let circuit = circuit();
        for seed in 0..10 {
            let a = RacingEnv::new(RacingConfig::default(), circuit.clone(), seed).unwrap();
            let b = RacingEnv::new(RacingConfig::default(), circuit.clone(), seed).unwrap();
            assert_eq!(a.obstacles(), b.obstacles());
            assert_eq!(a.obstacles().centres().len(), OBSTACLES);
            let s = circuit.start();
            assert!(!a.collides([s[0], s[1]]));
        }
    }

    #[test]
    fn features_have_the_documented_layout() {
        let env = RacingEnv::new(RacingConfig::default(), circuit(), 0).unwrap();
        let mut f = vec![0.0; env.feature_dim()];
        env.features(&mut f);
        assert_eq!(f.len(), 134);
        assert_eq!(&f[..4], env.state());
        assert_eq!(f[4], env.obstacles().centres()[0][0]);
        assert_eq!(&f[104..107], &env.circuit().track().point(0));
        assert_eq!(&f[131..134], &env.circuit().track().point(9));
    }

    #[test]
    fn leaving_the_lane_is_a_collision() {
        let mut env = RacingEnv::new(RacingConfig::default(), circuit(), 0).unwrap();
        let s = env.state;
        // Head perpendicular to the track at top speed: off the lane within a second.
        env.state = [s[0], s[1], s[2] + std::f32::consts::FRAC_PI_2, 8.0];
        let mut last = Termination::Running;
        for _ in 0..10 {
            last = env.step(&[0.0, 0.0]).termination;
            if last != Termination::Running {
                break;
            }
        }
        assert_eq!(last, Termination::Collision);
    }
}
