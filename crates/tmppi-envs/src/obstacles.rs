//! Disc obstacles: seeded placement with the rejection rule, and motion that bounces at
//! the map edge.

use tmppi::noise::Stream;

use crate::bounds::Bounds;
use crate::{DT, EnvError, Real};
use tmppi::{Flags, Num};

/// How a task places its discs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Number of discs.
    pub count: usize,
    /// Radius of every disc (m).
    pub radius: Real,
    /// Centres are uniform in this rectangle (m).
    pub region: Bounds,
    /// Candidates tried per disc before giving up.
    pub max_tries: usize,
    /// A candidate whose disc contains this point is rejected (the racing start pose).
    pub keep_clear: Option<[Real; 2]>,
}

/// The obstacles of one episode: disc centres in placement order, the first `moving`
/// of them with a velocity.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacles {
    radius: Real,
    map: Bounds,
    centres: Vec<[Real; 2]>,
    velocities: Vec<[Real; 2]>,
}

/// The obstacles of a task without any ([`Obstacles::none`]).
static NONE: Obstacles = Obstacles {
    radius: 0.0,
    map: Bounds::square(0.0),
    centres: Vec::new(),
    velocities: Vec::new(),
};

impl Obstacles {
    /// No obstacles: what [`crate::episode::Env::obstacles`] gives by default.
    pub fn none() -> &'static Obstacles {
        &NONE
    }

    /// Places `placement.count` discs from `rng`: a candidate centre is rejected when it
    /// lies within 2r (inclusive) of an accepted centre, when its disc contains
    /// `keep_clear`, or when `admits` says no (the racing map's band along its track;
    /// a rejection draws nothing more, so an `admits` that is always true changes no
    /// draw). Each of the first `moving` discs draws its speed U(0.1, 0.5) m/s and
    /// heading U(0, 2π) right after it is accepted. Moving discs bounce inside `map`.
    pub fn place(
        placement: &Placement,
        moving: usize,
        map: Bounds,
        rng: &mut Stream,
        admits: impl Fn([Real; 2]) -> bool,
    ) -> Result<Self, EnvError> {
        if moving > placement.count {
            return Err(EnvError::InvalidConfig {
                field: "moving_obstacles".into(),
                reason: format!("{moving} requested but the task has {}", placement.count),
            });
        }
        let (lo, hi) = (placement.region.lo, placement.region.hi);
        let min_distance = 2.0 * placement.radius;
        let mut centres: Vec<[Real; 2]> = Vec::with_capacity(placement.count);
        let mut velocities = Vec::with_capacity(moving);
        for index in 0..placement.count {
            let mut accepted = None;
            for _ in 0..placement.max_tries {
                let c = [
                    rng.uniform(lo[0].into(), hi[0].into()) as Real,
                    rng.uniform(lo[1].into(), hi[1].into()) as Real,
                ];
                let overlaps = centres.iter().any(|o| distance(*o, c) <= min_distance);
                let blocks_start = placement
                    .keep_clear
                    .is_some_and(|p| distance(p, c) <= placement.radius);
                if !overlaps && !blocks_start && admits(c) {
                    accepted = Some(c);
                    break;
                }
            }
            let Some(c) = accepted else {
                return Err(EnvError::Placement {
                    index,
                    count: placement.count,
                    tries: placement.max_tries,
                });
            };
            centres.push(c);
            if index < moving {
                let speed = rng.uniform(0.1, 0.5);
                let heading = rng.uniform(0.0, std::f64::consts::TAU);
                velocities.push([
                    (speed * heading.cos()) as Real,
                    (speed * heading.sin()) as Real,
                ]);
            }
        }
        Ok(Self {
            radius: placement.radius,
            map,
            centres,
            velocities,
        })
    }

    /// Disc radius (m).
    pub fn radius(&self) -> Real {
        self.radius
    }

    /// Current centres, in placement order.
    pub fn centres(&self) -> &[[Real; 2]] {
        &self.centres
    }

    /// Velocities of the moving discs (the first `velocities().len()` centres), m/s.
    pub fn velocities(&self) -> &[[Real; 2]] {
        &self.velocities
    }

    /// Number of moving discs.
    pub fn moving(&self) -> usize {
        self.velocities.len()
    }

    /// Whether `p` lies inside a disc (distance to a centre ≤ radius).
    pub fn contains(&self, p: [Real; 2]) -> bool {
        self.centres.iter().any(|&c| distance(c, p) <= self.radius)
    }

    /// Advances the moving discs by `dt`: a velocity component flips when the next
    /// centre would leave the map, and centres are clipped to the map.
    pub fn advance(&mut self, dt: Real) {
        let (lo, hi) = (self.map.lo, self.map.hi);
        for (c, v) in self.centres.iter_mut().zip(self.velocities.iter_mut()) {
            for d in 0..2 {
                let next = c[d] + v[d] * dt;
                if next > hi[d] || next < lo[d] {
                    v[d] = -v[d];
                }
                c[d] = (c[d] + v[d] * dt).clamp(lo[d], hi[d]);
            }
        }
    }
}

/// The planner's discs are this much larger than the true ones (m), so float rounding of `distance ≤ radius`
/// (the analytic test) can never make the planner call a colliding point free.
pub const DISC_MARGIN: Real = 1e-4;

/// The static discs a planning step's rollouts can reach, tested exactly.
///
/// Every rollout starts at `origin` and, after control t, lies within
/// reach_t = (t + 1) · v_max · dt of it; only the discs within reach_t + radius can be
/// hit at step t. The discs are kept nearest first, so step t tests a prefix of them:
/// a handful at most, none at the first steps. A point farther than reach_t counts as
/// a collision: it cannot come from a rollout of this step, and counting it blocked
/// keeps the test safe should one be planned from elsewhere.
#[derive(Debug, Clone, PartialEq)]
pub struct ReachableDiscs {
    origin: [Real; 2],
    /// (radius + [`DISC_MARGIN`])².
    radius_sq: Real,
    /// Per horizon step t, reach_t².
    reach_sq: Vec<Real>,
    /// Per horizon step t, how many of the kept discs (nearest first) it can reach.
    counts: Vec<usize>,
    xs: Vec<Real>,
    ys: Vec<Real>,
    /// (distance, centre) of the discs being sorted.
    sorting: Vec<(Real, [Real; 2])>,
}

impl ReachableDiscs {
    /// An empty set for discs of `radius` and rollouts of `horizon` steps at speeds up
    /// to `max_speed`, with room for `capacity` discs (the updates allocate nothing).
    pub fn new(radius: Real, capacity: usize, horizon: usize, max_speed: Real) -> Self {
        let horizon = horizon.max(1);
        let step_reach = max_speed * DT * 1.001;
        Self {
            origin: [0.0; 2],
            radius_sq: (radius + DISC_MARGIN).powi(2),
            reach_sq: (1..=horizon)
                .map(|t| (t as Real * step_reach + 1e-3).powi(2))
                .collect(),
            counts: vec![0; horizon],
            xs: Vec::with_capacity(capacity),
            ys: Vec::with_capacity(capacity),
            sorting: Vec::with_capacity(capacity),
        }
    }

    /// Keeps those of `centres` that some step can reach from `origin`, nearest first.
    pub fn update(&mut self, origin: [Real; 2], centres: impl IntoIterator<Item = [Real; 2]>) {
        self.origin = origin;
        let radius = self.radius_sq.sqrt();
        let farthest = self.reach() + radius;
        self.sorting.clear();
        self.sorting.extend(
            centres
                .into_iter()
                .map(|c| (distance(c, origin), c))
                .filter(|&(d, _)| d <= farthest),
        );
        // Insertion sort: a few dozen discs at most, and certain not to allocate.
        for i in 1..self.sorting.len() {
            let mut j = i;
            while j > 0 && self.sorting[j - 1].0 > self.sorting[j].0 {
                self.sorting.swap(j - 1, j);
                j -= 1;
            }
        }
        self.xs.clear();
        self.ys.clear();
        for &(_, c) in &self.sorting {
            self.xs.push(c[0]);
            self.ys.push(c[1]);
        }
        for (count, reach_sq) in self.counts.iter_mut().zip(&self.reach_sq) {
            let within = reach_sq.sqrt() + radius;
            *count = self.sorting.partition_point(|&(d, _)| d <= within);
        }
    }

    /// The discs kept, nearest first.
    pub fn centres(&self) -> impl Iterator<Item = [Real; 2]> + '_ {
        self.xs.iter().zip(&self.ys).map(|(&x, &y)| [x, y])
    }

    /// The rollouts' start.
    pub fn origin(&self) -> [Real; 2] {
        self.origin
    }

    /// How far a rollout can move from the origin by the end of the horizon (m).
    pub fn reach(&self) -> Real {
        self.reach_sq.last().copied().unwrap_or(0.0).sqrt()
    }

    /// How far a rollout can move from the origin after control t (m).
    pub fn reach_at(&self, t: usize) -> Real {
        self.reach_sq[t.min(self.reach_sq.len() - 1)].sqrt()
    }

    /// Where the points (px, py) at horizon step `t` are inside a kept disc (exact,
    /// with the [`DISC_MARGIN`]), beyond reach of the origin, or NaN: one point, or
    /// [`tmppi::LANES`] of them ([`Num`]).
    #[inline(always)]
    pub fn hits<R: Num>(&self, px: R, py: R, t: usize) -> R::Mask {
        let t = t.min(self.counts.len() - 1);
        let n = self.counts[t];
        // The nearest squared distance to a disc, then one comparison.
        let mut nearest = R::splat(Real::INFINITY);
        for (&cx, &cy) in self.xs[..n].iter().zip(&self.ys[..n]) {
            nearest = nearest.min(squared_distance(px - cx, py - cy));
        }
        let [ox, oy] = self.origin;
        // "Not within reach", so that a NaN point counts as a collision.
        let far = !squared_distance(px - ox, py - oy).le(self.reach_sq[t]);
        far | nearest.le(self.radius_sq)
    }
}

/// Where the points (px, py) are within `radius` of a disc moving at constant velocity,
/// at horizon step `t` (the state after control t): `predicted` holds (centre now,
/// velocity) per disc.
#[inline(always)]
pub(crate) fn predicted_hits<R: Num>(
    predicted: &[([Real; 2], [Real; 2])],
    radius: Real,
    px: R,
    py: R,
    t: usize,
) -> R::Mask {
    let ahead = (t + 1) as Real * DT;
    let mut hit = R::Mask::splat(false);
    for (c, v) in predicted {
        let centre = [c[0] + v[0] * ahead, c[1] + v[1] * ahead];
        hit |= distance_to(px, py, centre).le(radius);
    }
    hit
}

/// dx² + dy² (one multiply and one fused multiply-add).
#[inline(always)]
fn squared_distance<R: Num>(dx: R, dy: R) -> R {
    dx.mul_add(dx, dy.square())
}

/// Distance from the points (px, py) to `centre`.
#[inline(always)]
pub fn distance_to<R: Num>(px: R, py: R, centre: [Real; 2]) -> R {
    squared_distance(px - centre[0], py - centre[1]).sqrt()
}

/// Euclidean distance between two points.
#[inline]
pub fn distance(a: [Real; 2], b: [Real; 2]) -> Real {
    distance_to(a[0], a[1], b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nav_like() -> Placement {
        Placement {
            count: 15,
            radius: 1.0,
            region: Bounds::square(7.5),
            max_tries: 2000,
            keep_clear: None,
        }
    }

    /// The discs of `placement` on the map [−10, 10]², every centre admitted.
    fn place(placement: &Placement, moving: usize, seed: u64) -> Result<Obstacles, EnvError> {
        Obstacles::place(
            placement,
            moving,
            Bounds::square(10.0),
            &mut Stream::new(seed),
            |_| true,
        )
    }

    #[test]
    fn placement_never_overlaps_and_is_reproducible() {
        for seed in 0..50 {
            let a = place(&nav_like(), 5, seed).unwrap();
            let b = place(&nav_like(), 5, seed).unwrap();
            assert_eq!(a, b);
            let c = a.centres();
            assert_eq!(c.len(), 15);
            for i in 0..c.len() {
                assert!(c[i][0].abs() <= 7.5 && c[i][1].abs() <= 7.5);
                for j in 0..i {
                    assert!(
                        distance(c[i], c[j]) > 2.0,
                        "seed {seed}: {i} and {j} overlap"
                    );
                }
            }
            for v in a.velocities() {
                let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
                assert!((0.1..=0.5).contains(&speed), "speed {speed}");
            }
        }
        let a = place(&nav_like(), 0, 1).unwrap();
        let b = place(&nav_like(), 0, 2).unwrap();
        assert_ne!(a.centres(), b.centres());
    }

    #[test]
    fn the_start_is_kept_clear() {
        let placement = Placement {
            count: 5,
            radius: 2.0,
            region: Bounds::square(5.0),
            max_tries: 4000,
            keep_clear: Some([0.0, 0.0]),
        };
        for seed in 0..10 {
            let o = Obstacles::place(
                &placement,
                0,
                Bounds::square(40.0),
                &mut Stream::new(seed),
                |_| true,
            )
            .unwrap();
            assert!(!o.contains([0.0, 0.0]));
        }
    }

    #[test]
    fn impossible_placement_is_a_clear_error() {
        let placement = Placement {
            count: 200,
            ..nav_like()
        };
        let err = place(&placement, 0, 0).unwrap_err();
        assert!(err.to_string().contains("2000 tries"), "{err}");
        let err = place(&nav_like(), 16, 0).unwrap_err();
        assert!(err.to_string().contains("moving_obstacles"), "{err}");
    }

    #[test]
    fn moving_discs_bounce_inside_the_map() {
        let mut o = place(&nav_like(), 15, 3).unwrap();
        let speeds: Vec<[Real; 2]> = o.velocities().to_vec();
        for _ in 0..5000 {
            o.advance(0.1);
            assert!(
                o.centres()
                    .iter()
                    .all(|c| c[0].abs() <= 10.0 && c[1].abs() <= 10.0)
            );
        }
        // Bouncing flips signs but keeps the speed of each component.
        for (v, w) in o.velocities().iter().zip(&speeds) {
            assert_eq!(v[0].abs(), w[0].abs());
            assert_eq!(v[1].abs(), w[1].abs());
        }
        // A disc heading for the edge turns back.
        let mut one = Obstacles {
            radius: 1.0,
            map: Bounds::square(10.0),
            centres: vec![[9.98, 0.0]],
            velocities: vec![[0.5, 0.0]],
        };
        one.advance(0.1);
        assert_eq!(one.velocities()[0], [-0.5, 0.0]);
        assert!((one.centres()[0][0] - 9.93).abs() < 1e-5);
    }
}
