//! The problem a new user writes first, as `tmppi bench --task user` times it: a
//! unicycle among 15 discs, through the scalar `Dynamics::step` and `Cost::stage`
//! only (the planner's default lane adapters call them lane by lane), the way the
//! library's examples are written.

use tmppi::{ControlBounds, Cost, Dynamics, Real};

/// Time step (s).
const DT: Real = 0.1;

/// x = [px, py, θ], u = [v, ω], v ∈ [0, 2], ω ∈ [−1, 1].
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

/// Distance to the goal (9, 9), and 10⁴ inside any of 15 unit discs on a ring.
pub struct Discs(Vec<[Real; 2]>);

impl Default for Discs {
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

impl Cost for Discs {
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

/// The start: the corner opposite the goal, heading at it.
pub const START: [Real; 3] = [-9.0, -9.0, std::f32::consts::FRAC_PI_4];
