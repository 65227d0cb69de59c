//! Test systems shared by the integration tests and the benchmark.

use tmppi::{ControlBounds, Dynamics, Real};

/// Time step of the test systems (s).
pub const DT: Real = 0.1;

/// A unicycle (the navigation task's shape): x = [px, py, θ], u = [v, ω] with
/// v ∈ [0, 2], ω ∈ [−1, 1].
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
