//! Autonomous racing: a kinematic bicycle laps a closed track among 50 discs.
//!
//! State x = [px, py, θ, v], control u = [a, δ] with a ∈ [−2, 2] m/s², δ ∈ [−0.25,
//! 0.25] rad; px' = px + v cos θ dt, py' = py + v sin θ dt, θ' = wrap(θ + v tan δ / L dt)
//! with wheelbase L = 1 m, v' = clamp(v + a dt, −8, 8), positions clamped to the map
//! ([−40, 40]² for the built-in track).
//!
//! The reference of horizon step t is the centre-line point 3.0 + 0.85 (t + 1) m ahead
//! of the progress index (the nearest centre-line point, searched only up to 20 m ahead
//! so it never moves backwards). With r = (xr, yr, θr):
//! e_c = sin θr (px − xr) − cos θr (py − yr), e_l = −cos θr (px − xr) − sin θr (py − yr),
//! c = 2 e_c² + 3 e_l² + 2 (v − 8)² + 10000 · collision, a collision being a point
//! inside a disc or more than 2.6 m from the centre-line. Success: one lap (progress ≥
//! lap − 1.5 m) within 500 steps with no collision.
//!
//! A track file gets a map fitted to it ([`Circuit::fitted`], an extension of the
//! spec): its centre-line's bounding box and 10 m, obstacles at the built-in map's
//! count per metre of track (50 per 306.5 m) within 8 m of the centre-line (its
//! density per area), and a step budget in proportion to the lap (500 per 306.5 m).
//!
//! The study also names a drift-angle indicator; a kinematic bicycle cannot drift, so
//! [`RacingConfig::heading_indicator`] offers a heading-error indicator instead
//! (|wrap(θ − θr)| > 45° costs 5000), off by default.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use serde::{Deserialize, Serialize};
use tmppi::fastmath::sin_cos;
use tmppi::{ControlBounds, Cost, Dynamics, Flags, MppiConfig, Num, Real, Stage};

use crate::bounds::Bounds;
use crate::episode::{Env, StepResult, Termination};
use crate::field::{CELL, ClearanceField};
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
/// Step budget on the built-in track.
pub const STEP_BUDGET: usize = 500;
/// Number of obstacles on the built-in track, and in the absolute features on any.
pub const OBSTACLES: usize = 50;
/// On a fitted map, obstacle centres lie within this distance of the centre-line (m):
/// 70² / (2 · 306.5), so that at the built-in map's count per metre of track the discs
/// have its density per area (50 in [−35, 35]²).
pub const NEAR_TRACK: Real = 8.0;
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
/// Feature size: state, 50 obstacle centres (the 50 nearest the car on a map with more,
/// in placement order), 10 centre-line points (x, y, θ).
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
    /// How many of the obstacles move (the first ones placed), at most the circuit's.
    pub moving_obstacles: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    pub predict_motion: bool,
    /// Add the heading-error indicator (5000 when |wrap(θ − θr)| > 45°) to the cost.
    pub heading_indicator: bool,
}

/// A track with its map, its obstacles' placement, its step budget and its lane's
/// clearance field, built once and shared by every episode on it.
#[derive(Debug)]
pub struct Circuit {
    track: Track,
    /// Where the car and the moving obstacles stay.
    map: Bounds,
    /// How many obstacles, and where their centres are drawn.
    obstacles: usize,
    region: Bounds,
    /// Centres farther than this from the centre-line are rejected (a fitted map).
    near_track: Option<Real>,
    step_budget: usize,
    /// 2.6 m minus the distance to the centre-line, clamped (see [`crate::field`]). It
    /// covers the map and a cell beyond, so positions clamped to the map edge are on it.
    lane: ClearanceField,
}

/// The lane's clearance field of `track`: the union of the capsules of half-width
/// 2.6 m around its segments, over `map` and a cell beyond.
fn lane_field(track: &Track, map: Bounds) -> ClearanceField {
    let points = track.points();
    let segments = (0..points.len()).map(|i| {
        let (a, b) = (points[i], points[(i + 1) % points.len()]);
        ([a[0], a[1]], [b[0], b[1]])
    });
    ClearanceField::of_capsules(map.grown(CELL), LANE_HALF_WIDTH, segments)
}

/// The built-in track's length (m), the unit of a fitted map's obstacle count and step
/// budget.
fn builtin_length() -> f64 {
    static LENGTH: OnceLock<f64> = OnceLock::new();
    *LENGTH.get_or_init(|| f64::from(Track::builtin().length()))
}

impl Circuit {
    /// The built-in track on the spec's map: [−40, 40]², 50 discs with centres in
    /// [−35, 35]², 500 steps. Built once per process and shared (its lane field is the
    /// costliest part of a racing episode to build).
    pub fn builtin() -> Arc<Self> {
        static BUILTIN: OnceLock<Arc<Circuit>> = OnceLock::new();
        BUILTIN
            .get_or_init(|| {
                let (track, map) = (Track::builtin(), Bounds::square(MAP_HALF_SIZE));
                Arc::new(Self {
                    lane: lane_field(&track, map),
                    track,
                    map,
                    obstacles: OBSTACLES,
                    region: Bounds::square(35.0),
                    near_track: None,
                    step_budget: STEP_BUDGET,
                })
            })
            .clone()
    }

    /// `track` on the map fitted to it ([`Track::fitted_map`]): round(50 L / L₀)
    /// obstacles (at least one) with centres within [`NEAR_TRACK`] of the centre-line,
    /// and round(500 L / L₀) steps, for a lap of L metres and the built-in track's L₀.
    pub fn fitted(track: Track) -> Self {
        let laps = f64::from(track.length()) / builtin_length();
        let map = track.fitted_map();
        Self {
            lane: lane_field(&track, map),
            obstacles: ((OBSTACLES as f64 * laps).round() as usize).max(1),
            region: Bounds::around(track.points().iter().map(|p| [p[0], p[1]])).grown(NEAR_TRACK),
            near_track: Some(NEAR_TRACK),
            step_budget: ((STEP_BUDGET as f64 * laps).round() as usize).max(1),
            track,
            map,
        }
    }

    /// The map: where the car and the moving obstacles stay.
    pub fn map(&self) -> Bounds {
        self.map
    }

    /// The number of obstacles.
    pub fn obstacles(&self) -> usize {
        self.obstacles
    }

    /// The step budget of a lap.
    pub fn step_budget(&self) -> usize {
        self.step_budget
    }

    /// Whether an obstacle centre may lie at `c`: anywhere in the region on the
    /// built-in map, within [`NEAR_TRACK`] of the centre-line on a fitted one.
    pub fn admits(&self, c: [Real; 2]) -> bool {
        self.near_track
            .is_none_or(|near| self.track.distance_to_centreline(c) <= near)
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

    /// Obstacle placement on this circuit: the start point kept clear (with
    /// [`Circuit::admits`]).
    pub fn placement(&self) -> Placement {
        let s = self.start();
        Placement {
            count: self.obstacles,
            radius: OBSTACLE_RADIUS,
            region: self.region,
            max_tries: 4000,
            keep_clear: Some([s[0], s[1]]),
        }
    }
}

/// The kinematic bicycle on a map (positions clamped to it).
#[derive(Debug, Clone, Copy)]
pub struct RacingDynamics {
    /// The map the positions are clamped to.
    pub map: Bounds,
}

impl Default for RacingDynamics {
    /// On the built-in track's map, [−40, 40]².
    fn default() -> Self {
        Self {
            map: Bounds::square(MAP_HALF_SIZE),
        }
    }
}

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
        let Bounds { lo, hi } = self.map;
        next[0] = (v * c).mul_add(DT, x[0]).clamp(lo[0], hi[0]);
        next[1] = (v * s).mul_add(DT, x[1]).clamp(lo[1], hi[1]);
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

/// The racing task in the registry ([`crate::task`]): the built-in track, or one or
/// more track files (the episode of seed s on track s mod n), each circuit built once
/// for every episode on it.
#[derive(Debug, Clone)]
pub struct RacingTask {
    options: RacingOptions,
    circuits: Vec<Arc<Circuit>>,
    /// What each circuit is recorded by: for a file, its path, its SHA-256 (so that an
    /// edited file is never taken for the one a result used), its scale and how it was
    /// chosen, its map, obstacles and step budget.
    described: Vec<serde_json::Value>,
}

/// The racing task's options.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RacingOptions {
    /// How many obstacles move (the first ones placed), as the files record it.
    pub moving_obstacles: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    pub predict_motion: bool,
    /// Track CSVs (`x_m,y_m,w_tr_right_m,w_tr_left_m`) instead of the built-in track:
    /// one path, or a list (the episode of seed s drives track s mod n).
    #[serde(deserialize_with = "one_or_many")]
    pub track: Vec<PathBuf>,
    /// The scale of a single track file (when absent, [`Track::fitted_scale`]).
    pub track_scale: Option<Real>,
    /// The heading-error indicator in the cost.
    pub heading_indicator: bool,
}

/// A path or a list of paths.
fn one_or_many<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<PathBuf>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged, expecting = "a track file's path, or a list of them")]
    enum Paths {
        One(PathBuf),
        Many(Vec<PathBuf>),
    }
    Ok(match Paths::deserialize(d)? {
        Paths::One(p) => vec![p],
        Paths::Many(v) => v,
    })
}

/// A track file's circuit and its description: the track at `scale`, or at its fitted
/// scale.
fn circuit_of_file(
    path: &std::path::Path,
    scale: Option<Real>,
) -> Result<(Arc<Circuit>, serde_json::Value), EnvError> {
    let text = crate::track::read_csv_file(path)?;
    let source = path.display().to_string();
    let (scale, rule) = match scale {
        Some(s) => (s, "given"),
        None => (Track::fitted_scale(&text, &source)?, "fitted"),
    };
    let track = Track::from_csv_str(&text, scale, &source)?;
    let circuit = Circuit::fitted(track);
    let track = circuit.track();
    let description = serde_json::json!({
        "source": source,
        "length_m": track.length(),
        "points": track.len(),
        "sha256": crate::program::sha256_hex(text.as_bytes()),
        "scale": scale,
        "scale_rule": rule,
        "map": circuit.map(),
        "obstacles": circuit.obstacles(),
        "step_budget": circuit.step_budget(),
    });
    Ok((Arc::new(circuit), description))
}

impl RacingTask {
    /// The circuits, in the order episodes cycle through them.
    pub fn circuits(&self) -> &[Arc<Circuit>] {
        &self.circuits
    }
}

impl Task for RacingTask {
    type Env = RacingEnv;
    type Options = RacingOptions;
    const NAME: &'static str = "racing";

    fn new(options: RacingOptions) -> Result<Self, EnvError> {
        let invalid = |reason: &str| EnvError::InvalidConfig {
            field: "track_scale".into(),
            reason: reason.into(),
        };
        let (circuits, described) = match (options.track.as_slice(), options.track_scale) {
            ([], Some(_)) => return Err(invalid("it scales a track, and no track is given")),
            ([_, _, ..], Some(_)) => {
                return Err(invalid(
                    "it scales a single track; several are raced each at its fitted scale",
                ));
            }
            ([], None) => {
                let track = Circuit::builtin();
                let described = serde_json::json!({
                    "source": "built-in",
                    "length_m": track.track().length(),
                    "points": track.track().len(),
                });
                (vec![track], vec![described])
            }
            (paths, scale) => paths
                .iter()
                .map(|path| circuit_of_file(path, scale))
                .collect::<Result<Vec<_>, _>>()?
                .into_iter()
                .unzip(),
        };
        Ok(Self {
            options,
            circuits,
            described,
        })
    }

    fn episode(&self, seed: u64, moving_obstacles: usize) -> Result<RacingEnv, EnvError> {
        let config = RacingConfig {
            moving_obstacles,
            predict_motion: self.options.predict_motion,
            heading_indicator: self.options.heading_indicator,
        };
        let circuit = &self.circuits[(seed % self.circuits.len() as u64) as usize];
        RacingEnv::new(config, circuit.clone(), seed)
    }

    /// The options and the track: the built-in track's description is the study's,
    /// unchanged; a set of tracks is a list.
    fn describe(&self) -> serde_json::Value {
        let track = match self.described.as_slice() {
            [one] => one.clone(),
            many => many.into(),
        };
        serde_json::json!({
            "moving_obstacles": self.options.moving_obstacles,
            "predict_motion": self.options.predict_motion,
            "heading_indicator": self.options.heading_indicator,
            "track": track,
        })
    }

    /// The first circuit's map (a set's pictures show its first track).
    fn map(&self) -> MapView {
        let circuit = &self.circuits[0];
        MapView {
            bounds: circuit.map(),
            goal: None,
            lane: Some((circuit.track().points().to_vec(), LANE_HALF_WIDTH)),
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
    /// The obstacles in the absolute features: all of them when there are at most
    /// [`OBSTACLES`], else the [`OBSTACLES`] nearest the car, in placement order.
    featured: Vec<usize>,
    /// (squared distance, index) of every obstacle, for choosing `featured`.
    by_distance: Vec<(Real, usize)>,
}

impl RacingEnv {
    /// The episode of `seed` on `circuit`: obstacles placed from seed + 1000.
    pub fn new(config: RacingConfig, circuit: Arc<Circuit>, seed: u64) -> Result<Self, EnvError> {
        // How many obstacles may move depends on the circuit: the placement refuses
        // more than it has, naming `moving_obstacles`.
        let obstacles = Obstacles::place(
            &circuit.placement(),
            config.moving_obstacles,
            circuit.map(),
            &mut placement_stream(seed.wrapping_add(1000)),
            |c| circuit.admits(c),
        )?;
        let s = circuit.start();
        let count = obstacles.centres().len();
        let mut env = Self {
            config,
            state: [s[0], s[1], s[2], 0.0],
            obstacles,
            steps: 0,
            progress_index: 0,
            progress: 0.0,
            circuit,
            touches_lane: Vec::new(),
            featured: (0..count.min(OBSTACLES)).collect(),
            by_distance: Vec::with_capacity(count),
        };
        env.touches_lane = (0..count).map(|i| env.disc_touches_lane(i)).collect();
        env.choose_featured();
        Ok(env)
    }

    /// Chooses the obstacles of the absolute features: with more than [`OBSTACLES`],
    /// the nearest the car (ties to the first placed), kept in placement order.
    fn choose_featured(&mut self) {
        let centres = self.obstacles.centres();
        if centres.len() <= OBSTACLES {
            return;
        }
        let p = [self.state[0], self.state[1]];
        self.by_distance.clear();
        self.by_distance
            .extend(centres.iter().enumerate().map(|(i, &c)| {
                let (dx, dy) = (c[0] - p[0], c[1] - p[1]);
                (dx.mul_add(dx, dy * dy), i)
            }));
        self.by_distance
            .select_nth_unstable_by(OBSTACLES - 1, |a, b| {
                a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
            });
        self.featured.clear();
        self.featured
            .extend(self.by_distance[..OBSTACLES].iter().map(|&(_, i)| i));
        self.featured.sort_unstable();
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
        self.circuit.step_budget
    }
    fn dynamics(&self) -> RacingDynamics {
        RacingDynamics {
            map: self.circuit.map,
        }
    }

    fn planning_cost(&self, horizon: usize) -> RacingCost {
        let mut cost = RacingCost {
            circuit: self.circuit.clone(),
            references: vec![[0.0; 3]; horizon.max(1)],
            frames: vec![Frame::default(); horizon.max(1)],
            discs: ReachableDiscs::new(OBSTACLE_RADIUS, self.circuit.obstacles, horizon, MAX_SPEED),
            predicted: Vec::with_capacity(self.circuit.obstacles),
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
        let dynamics = self.dynamics();
        dynamics.control_bounds().clamp(&mut u);
        let mut next = [0.0; 4];
        dynamics.step(&self.state, &u, 0, &mut next);
        self.state = next;
        self.obstacles.advance(DT);
        for i in 0..self.obstacles.moving() {
            self.touches_lane[i] = self.disc_touches_lane(i);
        }
        self.steps += 1;
        self.choose_featured();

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
        } else if self.steps >= self.circuit.step_budget {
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
        // Padded with the last one, as the centre-line is (a map of fewer obstacles).
        let centres = self.obstacles.centres();
        let last = self.featured.last().map_or([0.0; 2], |&i| centres[i]);
        for (k, dst) in out[4..obstacles_end].chunks_exact_mut(2).enumerate() {
            dst.copy_from_slice(&self.featured.get(k).map_or(last, |&i| centres[i]));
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
        RacingDynamics::default().step(&[1.0, 2.0, 0.3, 5.0], &[1.0, 0.2], 0, &mut next);
        assert!((next[0] - (1.0 + 5.0 * 0.3f32.cos() * 0.1)).abs() < 1e-6);
        assert!((next[1] - (2.0 + 5.0 * 0.3f32.sin() * 0.1)).abs() < 1e-6);
        assert!((next[2] - (0.3 + 5.0 * 0.2f32.tan() * 0.1)).abs() < 1e-6);
        assert!((next[3] - 5.1).abs() < 1e-6);
        for i in -25..=25 {
            let delta = i as Real * 0.01;
            RacingDynamics::default().step(&[1.0, 2.0, 0.3, 5.0], &[0.0, delta], 0, &mut next);
            let exact = 0.3 + 5.0 * f64::from(delta).tan() * 0.1;
            assert!((f64::from(next[2]) - exact).abs() < 1e-6, "δ = {delta}");
        }
        // Steering beyond the limit is clamped to it.
        let mut limited = [0.0; 4];
        RacingDynamics::default().step(&[1.0, 2.0, 0.3, 5.0], &[0.0, 0.4], 0, &mut next);
        RacingDynamics::default().step(&[1.0, 2.0, 0.3, 5.0], &[0.0, MAX_STEER], 0, &mut limited);
        assert_eq!(next, limited);
        RacingDynamics::default().step(&[39.9, 0.0, 0.0, 8.0], &[2.0, 0.0], 0, &mut next);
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
            tmppi::check_lanes(&RacingDynamics::default(), &cost, &states, &controls, t).unwrap();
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
        env.obstacles =
            Obstacles::place(&no_discs, 0, circuit.map(), &mut Stream::new(0), |_| true).unwrap();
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

    /// The stadium of 10 m hairpins at `scale`, on the map fitted to it.
    fn stadium(scale: Real) -> Arc<Circuit> {
        let track = Track::from_polyline(&crate::track::stadium(), scale).unwrap();
        Arc::new(Circuit::fitted(track))
    }

    #[test]
    fn the_builtin_circuit_keeps_the_specs_map() {
        let c = circuit();
        assert_eq!(c.map(), Bounds::square(40.0));
        assert_eq!((c.obstacles(), c.step_budget()), (OBSTACLES, STEP_BUDGET));
        assert_eq!(c.placement().region, Bounds::square(35.0));
        assert!(c.admits([34.9, -34.9]));
        assert_eq!(c.lane().bounds().lo, Bounds::square(40.0 + CELL).lo);
        assert_eq!(c.lane().nodes(), [803, 803]);
        let task = RacingTask::new(RacingOptions::default()).unwrap();
        assert_eq!(
            task.describe()["track"],
            serde_json::json!({
                "source": "built-in",
                "length_m": c.track().length(),
                "points": c.track().len(),
            })
        );
    }

    #[test]
    fn a_fitted_map_has_the_builtin_obstacles_per_metre_near_the_track() {
        // At scale 2 the lap is 525 m: more obstacles than the features hold.
        let c = stadium(2.0);
        let track = c.track();
        let laps = f64::from(track.length()) / f64::from(Track::builtin().length());
        assert_eq!(c.map(), track.fitted_map());
        assert_eq!(c.obstacles(), (50.0 * laps).round() as usize);
        assert!(c.obstacles() > OBSTACLES);
        assert_eq!(c.step_budget(), (500.0 * laps).round() as usize);
        // The band's half-width gives the built-in map's density per area.
        let l0 = f64::from(Track::builtin().length());
        assert!((f64::from(NEAR_TRACK) - 70.0 * 70.0 / (2.0 * l0)).abs() < 0.05);
        for seed in 0..5 {
            let env = RacingEnv::new(RacingConfig::default(), c.clone(), seed).unwrap();
            let centres = env.obstacles().centres();
            assert_eq!(centres.len(), c.obstacles());
            for (i, &a) in centres.iter().enumerate() {
                assert!(track.distance_to_centreline(a) <= NEAR_TRACK, "{a:?}");
                assert!(
                    centres[..i]
                        .iter()
                        .all(|&b| distance(a, b) > 2.0 * OBSTACLE_RADIUS)
                );
            }
            let s = c.start();
            assert!(!env.collides([s[0], s[1]]));
        }
    }

    #[test]
    fn the_absolute_features_keep_the_50_nearest_obstacles_in_placement_order() {
        let c = stadium(2.0);
        let mut env = RacingEnv::new(RacingConfig::default(), c.clone(), 1).unwrap();
        let expected = |env: &RacingEnv| {
            let p = [env.state[0], env.state[1]];
            let centres = env.obstacles().centres();
            let mut order: Vec<usize> = (0..centres.len()).collect();
            order.sort_by(|&i, &j| {
                distance(centres[i], p)
                    .total_cmp(&distance(centres[j], p))
                    .then(i.cmp(&j))
            });
            let mut kept = order[..OBSTACLES].to_vec();
            kept.sort();
            kept.iter().flat_map(|&i| centres[i]).collect::<Vec<Real>>()
        };
        let mut f = vec![0.0; env.feature_dim()];
        for _ in 0..30 {
            env.features(&mut f);
            assert_eq!(f.len(), FEATURE_DIM);
            assert_eq!(&f[4..4 + 2 * OBSTACLES], &expected(&env)[..]);
            env.step(&[2.0, 0.1]);
        }
        // A map of fewer obstacles pads with the last one, as the centre-line is padded.
        let small = RacingEnv::new(RacingConfig::default(), stadium(0.29), 1).unwrap();
        let n = small.obstacles().centres().len();
        assert!(n < OBSTACLES);
        small.features(&mut f);
        let last = small.obstacles().centres()[n - 1];
        assert_eq!(&f[4 + 2 * (n - 1)..4 + 2 * n], &last);
        assert_eq!(&f[4 + 2 * (OBSTACLES - 1)..4 + 2 * OBSTACLES], &last);
    }

    #[test]
    fn the_car_stays_on_the_fitted_map() {
        let c = stadium(0.29);
        let env = RacingEnv::new(RacingConfig::default(), c.clone(), 0).unwrap();
        let map = c.map();
        let mut next = [0.0; 4];
        env.dynamics().step(
            &[map.hi[0] - 0.1, map.lo[1] + 0.1, -0.5, 8.0],
            &[0.0, 0.0],
            0,
            &mut next,
        );
        assert_eq!((next[0], next[1]), (map.hi[0], map.lo[1]));
        // The lane field covers the map and a cell beyond.
        let lane = c.lane().bounds();
        assert!(lane.lo[0] <= map.lo[0] && lane.hi[1] >= map.hi[1]);
    }

    #[test]
    fn several_tracks_alternate_by_seed_and_a_scale_needs_a_single_track() {
        let dir = std::env::temp_dir().join(format!("tmppi-racing-set-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut csv = String::from("x_m,y_m,w_tr_right_m,w_tr_left_m\n");
        for p in crate::track::stadium() {
            csv.push_str(&format!("{},{},3,3\n", p[0], p[1]));
        }
        let (a, b) = (dir.join("a.csv"), dir.join("b.csv"));
        std::fs::write(&a, &csv).unwrap();
        std::fs::write(&b, &csv).unwrap();
        let options = |scale| RacingOptions {
            track: vec![a.clone(), b.clone()],
            track_scale: scale,
            ..RacingOptions::default()
        };
        let task = RacingTask::new(options(None)).unwrap();
        assert_eq!(task.circuits().len(), 2);
        let described = task.describe();
        assert_eq!(described["track"][1]["scale"], 0.29f32);
        assert_eq!(described["track"][0]["scale_rule"], "fitted");
        let err = RacingTask::new(options(Some(1.0))).unwrap_err().to_string();
        assert!(
            err.contains("track_scale") && err.contains("single track"),
            "{err}"
        );
        // Anything but a path or a list of paths is named as such.
        let err = serde_json::from_value::<RacingOptions>(serde_json::json!({"track": 5}))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("a track file's path, or a list of them"),
            "{err}"
        );
        let e3 = task.episode(3, 0).unwrap();
        assert!(Arc::ptr_eq(&e3.circuit, &task.circuits()[1]));
        std::fs::remove_dir_all(&dir).ok();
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
