//! The problem a new user writes first, in one place for the tests, the criterion
//! benchmark and `tmppi bench --task user`: a unicycle driving to (9, 9) among 15 unit
//! discs on a ring, written once against [`Num`] (the planner rolls it out
//! [`crate::LANES`] samples at a time through the same code).
//!
//! ```
//! use tmppi::demo::{RingDiscs, START, Unicycle};
//! use tmppi::{Controller, Mppi, MppiConfig};
//! let mut mppi = Mppi::new(MppiConfig::default(), Unicycle, RingDiscs::default())?;
//! mppi.reset(0);
//! let u = mppi.command(&START)?;
//! assert!(u[0] >= 0.0 && u[0] <= 2.0);
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! ```

use crate::{ControlBounds, Cost, Dynamics, Flags, Num, Real, Stage};

/// Time step of the unicycle (s).
pub const DT: Real = 0.1;

/// The start: the corner opposite the goal, heading at it.
pub const START: [Real; 3] = [-9.0, -9.0, std::f32::consts::FRAC_PI_4];

/// x = [px, py, θ], u = [v, ω] with v ∈ [0, 2], ω ∈ [−1, 1]:
/// p' = p + v (cos θ, sin θ) dt, θ' = θ + ω dt.
pub struct Unicycle;

impl Dynamics for Unicycle {
    fn state_dim(&self) -> usize {
        3
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(0.0, 2.0), (-1.0, 1.0)])
    }
    #[inline(always)]
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        let (s, c) = x[2].sin_cos();
        next[0] = x[0] + u[0] * c * DT;
        next[1] = x[1] + u[0] * s * DT;
        next[2] = x[2] + u[1] * DT;
    }
}

/// The stage cost: the distance to the goal (9, 9), and 10⁴ inside any of the unit
/// discs (a collision).
pub struct RingDiscs(pub Vec<[Real; 2]>);

impl Default for RingDiscs {
    /// 15 discs on a ring of radius 6 around the origin, 0.7 rad apart.
    fn default() -> Self {
        Self(
            (0..15)
                .map(|i| {
                    let a = i as Real * 0.7;
                    [6.0 * a.cos(), 6.0 * a.sin()]
                })
                .collect(),
        )
    }
}

impl Cost for RingDiscs {
    #[inline(always)]
    fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
        let (px, py) = (x[0], x[1]);
        let mut hit = R::Mask::splat(false);
        for o in &self.0 {
            hit |= ((px - o[0]).square() + (py - o[1]).square()).le(1.0);
        }
        let goal = ((px - 9.0).square() + (py - 9.0).square()).sqrt();
        Stage::with_collision(goal + R::select(hit, 1.0e4, 0.0), hit)
    }
}
