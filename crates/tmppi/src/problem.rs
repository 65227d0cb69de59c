//! The planning problem a user supplies: dynamics and cost.

use crate::Real;

/// Lower and upper bounds of each control dimension (inclusive).
#[derive(Debug, Clone, PartialEq)]
pub struct ControlBounds {
    /// Lower bound per control dimension.
    pub lower: Vec<Real>,
    /// Upper bound per control dimension.
    pub upper: Vec<Real>,
}

impl ControlBounds {
    /// Bounds from `(lower, upper)` pairs, one per control dimension.
    pub fn new(pairs: &[(Real, Real)]) -> Self {
        Self {
            lower: pairs.iter().map(|p| p.0).collect(),
            upper: pairs.iter().map(|p| p.1).collect(),
        }
    }

    /// No bounds: every dimension in (−∞, ∞).
    pub fn unbounded(control_dim: usize) -> Self {
        Self {
            lower: vec![Real::NEG_INFINITY; control_dim],
            upper: vec![Real::INFINITY; control_dim],
        }
    }

    /// Number of control dimensions.
    pub fn dim(&self) -> usize {
        self.lower.len()
    }

    /// Clamps `control` (one control vector, or a flattened sequence of them) in place.
    #[inline]
    pub fn clamp(&self, control: &mut [Real]) {
        let m = self.lower.len();
        for u in control.chunks_exact_mut(m) {
            for ((ui, &lo), &hi) in u.iter_mut().zip(&self.lower).zip(&self.upper) {
                *ui = ui.max(lo).min(hi);
            }
        }
    }

    /// Whether `control` (one vector or a flattened sequence) lies inside the bounds.
    pub fn contains(&self, control: &[Real]) -> bool {
        let m = self.lower.len();
        control.chunks_exact(m).all(|u| {
            u.iter()
                .zip(&self.lower)
                .zip(&self.upper)
                .all(|((&ui, &lo), &hi)| lo <= ui && ui <= hi)
        })
    }
}

/// Discrete-time dynamics x_{t+1} = f(x_t, u_t) of one sample.
///
/// Implementations are pure (`&self`) and `Sync`, so rollouts run in parallel.
pub trait Dynamics: Sync {
    /// Length of the state vector.
    fn state_dim(&self) -> usize;

    /// Length of the control vector.
    fn control_dim(&self) -> usize;

    /// Control bounds; every sampled control is clamped to them before it is rolled out.
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::unbounded(self.control_dim())
    }

    /// Writes f(state, control) into `next`. `next` never aliases `state`.
    fn step(&self, state: &[Real], control: &[Real], next: &mut [Real]);
}

/// The cost of one rolled-out sample: S = Σ_t c(x_{t+1}, u_t, t) + terminal(x_H).
pub trait Cost: Sync {
    /// Stage cost of the state `next` reached by applying `control` at horizon step `t`
    /// (`t` = 0 for the first control of the plan, so `next` is x_{t+1}).
    fn stage(&self, next: &[Real], control: &[Real], t: usize) -> Real;

    /// Terminal cost of the last state of the rollout. Zero unless overridden.
    fn terminal(&self, _last: &[Real]) -> Real {
        0.0
    }

    /// The stage cost and whether `next` is a collision, for the diagnostics
    /// (share of colliding samples). Override it when the cost knows about collisions;
    /// by default no state collides.
    #[inline]
    fn stage_with_collision(&self, next: &[Real], control: &[Real], t: usize) -> (Real, bool) {
        (self.stage(next, control, t), false)
    }
}

impl<T: Dynamics + ?Sized> Dynamics for &T {
    fn state_dim(&self) -> usize {
        (**self).state_dim()
    }
    fn control_dim(&self) -> usize {
        (**self).control_dim()
    }
    fn control_bounds(&self) -> ControlBounds {
        (**self).control_bounds()
    }
    fn step(&self, state: &[Real], control: &[Real], next: &mut [Real]) {
        (**self).step(state, control, next)
    }
}

impl<T: Cost + ?Sized> Cost for &T {
    fn stage(&self, next: &[Real], control: &[Real], t: usize) -> Real {
        (**self).stage(next, control, t)
    }
    fn terminal(&self, last: &[Real]) -> Real {
        (**self).terminal(last)
    }
    fn stage_with_collision(&self, next: &[Real], control: &[Real], t: usize) -> (Real, bool) {
        (**self).stage_with_collision(next, control, t)
    }
}
