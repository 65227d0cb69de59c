//! The planning problem a user supplies: dynamics and cost.

use crate::Real;

/// Samples rolled out together: the planner keeps them in structure-of-arrays layout,
/// `x[i][l]` being entry i of lane l, so a loop over lanes vectorises.
pub const LANES: usize = 8;

/// One value per lane.
pub type Lanes = [Real; LANES];

/// One flag per lane: 0 is false, anything else true. (Integers rather than `bool`s,
/// which the compiler moves between vector and scalar registers one byte at a time.)
pub type Mask = [u32; LANES];

/// The largest state and control dimension the default lane-wise methods support (they
/// copy one lane at a time into buffers on the stack); [`crate::Mppi::new`] checks it.
pub const MAX_DIM: usize = 64;

/// Copies lane `l` of `lanes` into `out`.
#[inline(always)]
fn gather(lanes: &[Lanes], l: usize, out: &mut [Real]) {
    for (o, x) in out.iter_mut().zip(lanes) {
        *o = x[l];
    }
}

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

    /// [`Dynamics::step`] for [`LANES`] samples at once, in structure-of-arrays layout:
    /// `state[i][l]` is entry i of lane l (`state.len()` = n, `control.len()` = m).
    ///
    /// The planner only calls this one. The default steps lane by lane; override it with
    /// a branch-free loop over the lanes (the same arithmetic as `step`) so the compiler
    /// vectorises it.
    #[inline]
    fn step_lanes(&self, state: &[Lanes], control: &[Lanes], next: &mut [Lanes]) {
        let (n, m) = (state.len(), control.len());
        let (mut x, mut u, mut y) = ([0.0; MAX_DIM], [0.0; MAX_DIM], [0.0; MAX_DIM]);
        for l in 0..LANES {
            gather(state, l, &mut x[..n]);
            gather(control, l, &mut u[..m]);
            self.step(&x[..n], &u[..m], &mut y[..n]);
            for (lanes, &v) in next.iter_mut().zip(&y[..n]) {
                lanes[l] = v;
            }
        }
    }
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

    /// [`Cost::stage_with_collision`] for [`LANES`] samples at once (layout as in
    /// [`Dynamics::step_lanes`]): adds each lane's stage cost to `cost[l]` and makes
    /// `collided[l]` non-zero when its state collides (never clearing it).
    ///
    /// The planner only calls this one. The default works lane by lane; override it with
    /// a branch-free loop over the lanes so the compiler vectorises it.
    #[inline]
    fn stage_lanes(
        &self,
        next: &[Lanes],
        control: &[Lanes],
        t: usize,
        cost: &mut Lanes,
        collided: &mut Mask,
    ) {
        let (n, m) = (next.len(), control.len());
        let (mut x, mut u) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
        for l in 0..LANES {
            gather(next, l, &mut x[..n]);
            gather(control, l, &mut u[..m]);
            let (c, hit) = self.stage_with_collision(&x[..n], &u[..m], t);
            cost[l] += c;
            collided[l] |= u32::from(hit);
        }
    }

    /// Adds [`Cost::terminal`] of each lane's last state to `cost[l]`.
    #[inline]
    fn terminal_lanes(&self, last: &[Lanes], cost: &mut Lanes) {
        let mut x = [0.0; MAX_DIM];
        for (l, c) in cost.iter_mut().enumerate() {
            gather(last, l, &mut x[..last.len()]);
            *c += self.terminal(&x[..last.len()]);
        }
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
    #[inline]
    fn step_lanes(&self, state: &[Lanes], control: &[Lanes], next: &mut [Lanes]) {
        (**self).step_lanes(state, control, next)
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
    #[inline]
    fn stage_lanes(
        &self,
        next: &[Lanes],
        control: &[Lanes],
        t: usize,
        cost: &mut Lanes,
        collided: &mut Mask,
    ) {
        (**self).stage_lanes(next, control, t, cost, collided)
    }
    #[inline]
    fn terminal_lanes(&self, last: &[Lanes], cost: &mut Lanes) {
        (**self).terminal_lanes(last, cost)
    }
}
