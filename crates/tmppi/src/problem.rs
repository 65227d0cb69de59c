//! The planning problem a user supplies: dynamics and cost, written once against
//! [`Num`] for one sample and for [`LANES`] samples at once.

use crate::Real;
use crate::num::{Flags, LANES, Lanes, Mask, Num, Stage};
use crate::simd::{Dispatch, Kernel, VectorUnit};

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

/// Discrete-time dynamics x_{t+1} = f(x_t, u_t, t).
///
/// [`Dynamics::step`] is written once, generically over the number type [`Num`]
/// (see [`crate::num`]): with `R = Real` it steps one sample (the simulation, the
/// checks), with `R = Lanes` [`LANES`] samples at once (the planner's rollouts), and the
/// two agree bit for bit. Implementations are pure (`&self`) and `Sync`, so rollouts
/// run in parallel.
///
/// ```
/// use tmppi::{ControlBounds, Dynamics, Lanes, Num, Real};
///
/// /// A double integrator: x = [position, velocity], u = [acceleration].
/// struct Cart;
///
/// impl Dynamics for Cart {
///     fn state_dim(&self) -> usize { 2 }
///     fn control_dim(&self) -> usize { 1 }
///     fn control_bounds(&self) -> ControlBounds { ControlBounds::new(&[(-1.0, 1.0)]) }
///     fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
///         next[0] = x[0] + x[1] * 0.1; // constants on the right
///         next[1] = x[1] + u[0] * 0.1;
///     }
/// }
///
/// let mut next = [0.0; 2];
/// Cart.step(&[1.0, 2.0], &[0.5], 0, &mut next);
/// assert_eq!(next, [1.2, 2.05]);
/// // The same code on 16 samples at once gives the same bits lane by lane.
/// let (x, u) = ([Lanes::splat(1.0), Lanes::splat(2.0)], [Lanes::splat(0.5)]);
/// let mut lanes = [Lanes::splat(0.0); 2];
/// Cart.step(&x, &u, 0, &mut lanes);
/// assert_eq!(lanes[1].lane(7), next[1]);
/// ```
pub trait Dynamics: Sync {
    /// Length of the state vector.
    fn state_dim(&self) -> usize;

    /// Length of the control vector.
    fn control_dim(&self) -> usize;

    /// Control bounds; every sampled control is clamped to them before it is rolled out.
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::unbounded(self.control_dim())
    }

    /// Writes f(state, control, t) into `next` (`state.len()` = n, `control.len()` = m;
    /// `next` never aliases `state`). `t` is the horizon step of `control` (0 for the
    /// first control of a plan, and for a step of the real system); most dynamics
    /// ignore it.
    fn step<R: Num>(&self, state: &[R], control: &[R], t: usize, next: &mut [R]);

    /// The step the planner calls on its rollouts: [`Dynamics::step`] on [`LANES`]
    /// samples. Override it only with hand-tuned lane code, and check that against the
    /// scalar step with [`check_lanes`].
    #[inline(always)]
    fn step_lanes(&self, state: &[Lanes], control: &[Lanes], t: usize, next: &mut [Lanes]) {
        self.step(state, control, t, next)
    }

    /// How many blocks of [`LANES`] samples the planner steps side by side through
    /// [`Dynamics::step_blocks`] and [`Cost::stage_blocks`] (at most
    /// [`MAX_BLOCKS_TOGETHER`]). 1, the default, steps one block at a time through
    /// [`Dynamics::step_lanes`]. A model whose every operation carries a fixed cost of its
    /// own, such as an interpreter ([`crate::program`]) or a network, pays it once for
    /// many blocks. Rollouts whose states are recorded go one block at a time.
    fn blocks_together(&self) -> usize {
        1
    }

    /// [`Dynamics::step_lanes`] on blocks side by side: block b's state is
    /// `state[b n .. (b + 1) n]`, its control `control[b m .. (b + 1) m]` and its next
    /// state `next[b n .. (b + 1) n]`. It must give what `step_lanes` gives each block
    /// (the default calls it on each).
    #[inline(always)]
    fn step_blocks(&self, state: &[Lanes], control: &[Lanes], t: usize, next: &mut [Lanes]) {
        let (n, m) = (self.state_dim(), self.control_dim());
        for ((x, u), y) in state
            .chunks_exact(n)
            .zip(control.chunks_exact(m))
            .zip(next.chunks_exact_mut(n))
        {
            self.step_lanes(x, u, t, y);
        }
    }
}

/// The most blocks of samples the planner steps side by side
/// ([`Dynamics::blocks_together`]).
pub const MAX_BLOCKS_TOGETHER: usize = 16;

/// The cost of one rolled-out sample: S = Σ_t c(x_{t+1}, u_t, t) + φ(x_H), the planner
/// adding up the stages.
///
/// Written once against [`Num`], like [`Dynamics::step`]: branches become masks and
/// [`Num::select`].
///
/// ```
/// use tmppi::{Cost, Num, Stage};
///
/// /// Distance to x = 1, plus 100 where |x| > 2 (a collision).
/// struct Reach;
///
/// impl Cost for Reach {
///     fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
///         let off = x[0].abs().gt(2.0);
///         Stage::with_collision((x[0] - 1.0).abs() + R::select(off, 100.0, 0.0), off)
///     }
/// }
///
/// assert_eq!(Reach.stage(&[0.5f32], &[0.0], 0).cost, 0.5);
/// let hit = Reach.stage(&[3.0f32], &[0.0], 0);
/// assert!(hit.collided && hit.cost == 102.0);
/// ```
pub trait Cost: Sync {
    /// Stage cost of the state `next` reached by applying `control` at horizon step `t`
    /// (`t` = 0 for the first control of the plan, so `next` is x_{t+1}), and where that
    /// state collides (for the diagnostics' share of colliding samples; [`Stage::new`]
    /// when the cost knows no collisions).
    fn stage<R: Num>(&self, next: &[R], control: &[R], t: usize) -> Stage<R>;

    /// Terminal cost φ of the last state of the rollout. Zero unless overridden.
    #[inline(always)]
    fn terminal<R: Num>(&self, _last: &[R]) -> R {
        R::splat(0.0)
    }

    /// The stage the planner calls on its rollouts: [`Cost::stage`] on [`LANES`]
    /// samples. Override it only with hand-tuned lane code (see [`check_lanes`]).
    #[inline(always)]
    fn stage_lanes(&self, next: &[Lanes], control: &[Lanes], t: usize) -> Stage<Lanes> {
        self.stage(next, control, t)
    }

    /// [`Cost::terminal`] on [`LANES`] samples, as the planner calls it.
    #[inline(always)]
    fn terminal_lanes(&self, last: &[Lanes]) -> Lanes {
        self.terminal(last)
    }

    /// [`Cost::stage_lanes`] on blocks side by side ([`Dynamics::blocks_together`]),
    /// added up: block b's state is `next[b n .. (b + 1) n]` and its control
    /// `control[b m .. (b + 1) m]`, for n = `next.len() / costs.len()`; its stage cost is
    /// added to `costs[b]` and its collisions to `collided[b]`. It must give what
    /// `stage_lanes` gives each block (the default calls it on each).
    #[inline(always)]
    fn stage_blocks(
        &self,
        next: &[Lanes],
        control: &[Lanes],
        t: usize,
        costs: &mut [Lanes],
        collided: &mut [Mask],
    ) {
        let (n, m) = (next.len() / costs.len(), control.len() / costs.len());
        let blocks = next.chunks_exact(n).zip(control.chunks_exact(m));
        for ((x, u), (cost, hit)) in blocks.zip(costs.iter_mut().zip(collided)) {
            let stage = self.stage_lanes(x, u, t);
            *cost += stage.cost;
            *hit |= stage.collided;
        }
    }

    /// [`Cost::terminal_lanes`] on blocks side by side, as [`Cost::stage_blocks`]: block
    /// b's cost goes to `costs[b]`.
    #[inline(always)]
    fn terminal_blocks(&self, last: &[Lanes], costs: &mut [Lanes]) {
        let n = last.len() / costs.len();
        for (x, cost) in last.chunks_exact(n).zip(costs) {
            *cost = self.terminal_lanes(x);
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
    #[inline(always)]
    fn step<R: Num>(&self, state: &[R], control: &[R], t: usize, next: &mut [R]) {
        (**self).step(state, control, t, next)
    }
    #[inline(always)]
    fn step_lanes(&self, state: &[Lanes], control: &[Lanes], t: usize, next: &mut [Lanes]) {
        (**self).step_lanes(state, control, t, next)
    }
    fn blocks_together(&self) -> usize {
        (**self).blocks_together()
    }
    #[inline(always)]
    fn step_blocks(&self, state: &[Lanes], control: &[Lanes], t: usize, next: &mut [Lanes]) {
        (**self).step_blocks(state, control, t, next)
    }
}

impl<T: Cost + ?Sized> Cost for &T {
    #[inline(always)]
    fn stage<R: Num>(&self, next: &[R], control: &[R], t: usize) -> Stage<R> {
        (**self).stage(next, control, t)
    }
    #[inline(always)]
    fn terminal<R: Num>(&self, last: &[R]) -> R {
        (**self).terminal(last)
    }
    #[inline(always)]
    fn stage_lanes(&self, next: &[Lanes], control: &[Lanes], t: usize) -> Stage<Lanes> {
        (**self).stage_lanes(next, control, t)
    }
    #[inline(always)]
    fn terminal_lanes(&self, last: &[Lanes]) -> Lanes {
        (**self).terminal_lanes(last)
    }
    #[inline(always)]
    fn stage_blocks(
        &self,
        next: &[Lanes],
        control: &[Lanes],
        t: usize,
        costs: &mut [Lanes],
        collided: &mut [Mask],
    ) {
        (**self).stage_blocks(next, control, t, costs, collided)
    }
    #[inline(always)]
    fn terminal_blocks(&self, last: &[Lanes], costs: &mut [Lanes]) {
        (**self).terminal_blocks(last, costs)
    }
}

/// Where a model's lane path ([`Dynamics::step_lanes`], [`Cost::stage_lanes`],
/// [`Cost::terminal_lanes`]) and its scalar path disagree: see [`check_lanes`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{what} of case {case} on {}: the lanes give {lanes}, the scalar path {scalar}", .vector_unit.name())]
pub struct LaneMismatch {
    /// What differs: "state entry i", "stage cost", "collision" or "terminal cost".
    pub what: String,
    /// The case (row of `states` and `controls`).
    pub case: usize,
    /// The vector unit the lane path ran on.
    pub vector_unit: VectorUnit,
    /// The lanes' value.
    pub lanes: Real,
    /// The scalar path's value.
    pub scalar: Real,
}

/// Checks that a model's lane path agrees bit for bit with its scalar path (NaN
/// matching NaN) on every case, on every vector unit the CPU has (the planner's
/// rollouts run on the widest, [`VectorUnit`]): row i of `states` (n entries each) with
/// row i of `controls` (m each), at horizon step `t`: the next state, the stage cost and
/// collision at that next state, and the terminal cost there.
///
/// A model written once against [`Num`] passes by construction; this is for one whose
/// lane methods are written by hand.
///
/// ```
/// use tmppi::demo::{RingDiscs, Unicycle};
/// let states = [[-9.0, -9.0, 0.8], [5.0, 1.0, -3.0], [0.0, 6.0, 1.0]].concat();
/// let controls = [[2.0, 1.0], [0.5, -1.0], [1.0, 0.0]].concat();
/// tmppi::check_lanes(&Unicycle, &RingDiscs::default(), &states, &controls, 3)?;
/// # Ok::<(), tmppi::LaneMismatch>(())
/// ```
///
/// # Panics
///
/// When the model has no state or control entries, or `states` and `controls` do not
/// hold the same number (at least one) of whole rows.
pub fn check_lanes<D: Dynamics, C: Cost>(
    dynamics: &D,
    cost: &C,
    states: &[Real],
    controls: &[Real],
    t: usize,
) -> Result<(), LaneMismatch> {
    let (n, m) = (dynamics.state_dim(), dynamics.control_dim());
    assert!(
        n > 0 && m > 0,
        "check_lanes: the model has n = {n} states, m = {m} controls"
    );
    let cases = states.len() / n;
    assert!(
        cases > 0 && states.len() == cases * n && controls.len() == cases * m,
        "check_lanes: {} state and {} control values are not the same number (at least one) \
         of rows of n = {n} and m = {m}",
        states.len(),
        controls.len()
    );
    let mut units: Vec<Dispatch> = Vec::new();
    for cap in VectorUnit::ALL {
        let unit = Dispatch::new(cap);
        if units.iter().all(|u| u.unit() != unit.unit()) {
            units.push(unit);
        }
    }
    let (mut x, mut u, mut y) = (
        vec![Lanes::ZERO; n],
        vec![Lanes::ZERO; m],
        vec![Lanes::ZERO; n],
    );
    let mut scalar_next = vec![0.0; n];
    for first in (0..cases).step_by(LANES) {
        // Cases first .. first + LANES in the lanes; the last block repeats its last case.
        let case = |l: usize| (first + l).min(cases - 1);
        for (i, lanes) in x.iter_mut().enumerate() {
            *lanes = Lanes::from_fn(|l| states[case(l) * n + i]);
        }
        for (j, lanes) in u.iter_mut().enumerate() {
            *lanes = Lanes::from_fn(|l| controls[case(l) * m + j]);
        }
        for &unit in &units {
            let (stage, terminal) = unit.run(LanePath {
                dynamics,
                cost,
                x: &x,
                u: &u,
                t,
                y: &mut y,
            });
            for l in 0..LANES.min(cases - first) {
                let k = case(l);
                let (state, control) = (&states[k * n..(k + 1) * n], &controls[k * m..(k + 1) * m]);
                dynamics.step(state, control, t, &mut scalar_next);
                let scalar_stage = cost.stage(&scalar_next, control, t);
                let lane = |x: &Lanes| x[l];
                let collided = |b: bool| Real::from(u8::from(b));
                let pairs = y
                    .iter()
                    .map(lane)
                    .zip(scalar_next.iter().copied())
                    .enumerate()
                    .map(|(i, pair)| (format!("state entry {i}"), pair))
                    .chain([
                        ("stage cost".into(), (stage.cost[l], scalar_stage.cost)),
                        (
                            "collision".into(),
                            (
                                collided(stage.collided.lane(l)),
                                collided(scalar_stage.collided),
                            ),
                        ),
                        (
                            "terminal cost".into(),
                            (terminal[l], cost.terminal(&scalar_next)),
                        ),
                    ]);
                for (what, (lanes, scalar)) in pairs {
                    if lanes.to_bits() != scalar.to_bits() && !(lanes.is_nan() && scalar.is_nan()) {
                        let vector_unit = unit.unit();
                        return Err(LaneMismatch {
                            what,
                            case: k,
                            vector_unit,
                            lanes,
                            scalar,
                        });
                    }
                }
            }
        }
    }
    Ok(())
}

/// One block of [`check_lanes`]: the model's lane path, compiled for a vector unit.
struct LanePath<'a, D, C> {
    dynamics: &'a D,
    cost: &'a C,
    x: &'a [Lanes],
    u: &'a [Lanes],
    t: usize,
    y: &'a mut [Lanes],
}

impl<D: Dynamics, C: Cost> Kernel for LanePath<'_, D, C> {
    type Output = (Stage<Lanes>, Lanes);
    #[inline(always)]
    fn run(self) -> Self::Output {
        self.dynamics.step_lanes(self.x, self.u, self.t, self.y);
        (
            self.cost.stage_lanes(self.y, self.u, self.t),
            self.cost.terminal_lanes(self.y),
        )
    }
}
