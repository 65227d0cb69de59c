//! The problem a new user writes first, in one place for the tests, the criterion
//! benchmark and `tmppi bench --task user`: a unicycle driving to (9, 9) among 15 unit
//! discs on a ring, through the scalar [`Dynamics::step`] and [`Cost::stage`] only (the
//! planner's default lane adapters call them lane by lane).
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

use crate::{ControlBounds, Cost, Dynamics, Real};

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
    fn step(&self, x: &[Real], u: &[Real], next: &mut [Real]) {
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
    fn stage(&self, x: &[Real], u: &[Real], t: usize) -> Real {
        self.stage_with_collision(x, u, t).0
    }
    fn stage_with_collision(&self, x: &[Real], _u: &[Real], _t: usize) -> (Real, bool) {
        let hit = self
            .0
            .iter()
            .any(|o| (x[0] - o[0]).powi(2) + (x[1] - o[1]).powi(2) <= 1.0);
        let goal = ((x[0] - 9.0).powi(2) + (x[1] - 9.0).powi(2)).sqrt();
        (goal + if hit { 1.0e4 } else { 0.0 }, hit)
    }
}
