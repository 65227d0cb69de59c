//! One model, two widths: the number type [`Num`] that a problem's dynamics and cost are
//! written against, implemented by [`Real`] (one sample) and by [`Lanes`] ([`LANES`]
//! samples side by side).
//!
//! The planner rolls samples out [`LANES`] at a time, state entry i of lane l being
//! `x[i][l]`. A model written once, generically,
//!
//! ```
//! use tmppi::Num;
//! /// θ̇' = θ̇ + (15 sin θ + 3u) dt, |θ̇| ≤ 8; θ' = θ + θ̇' dt (dt = 0.05).
//! fn pendulum<R: Num>(x: &[R], u: &[R], next: &mut [R]) {
//!     let omega = (x[1] + (x[0].sin() * 15.0 + u[0] * 3.0) * 0.05).clamp(-8.0, 8.0);
//!     next[1] = omega;
//!     next[0] = x[0] + omega * 0.05;
//! }
//! let (mut one, mut lanes) = ([0.0; 2], [tmppi::Lanes::ZERO; 2]);
//! pendulum(&[1.0, 0.5], &[2.0], &mut one);
//! pendulum(&[1.0.into(), 0.5.into()], &[2.0.into()], &mut lanes);
//! assert_eq!(one, [lanes[0][3], lanes[1][3]]); // every lane as the scalar, bit for bit
//! ```
//!
//! is one straight-line computation for `R = Real` and, for `R = Lanes`, the same
//! computation lane by lane, which the compiler turns into vector instructions: every
//! operation of [`Lanes`] is a loop over its lanes of the scalar operation, so the two
//! agree bit for bit by construction. The rules that make the vector code fast:
//!
//! - no branches on values: compare into a mask ([`Num::lt`] …) and [`Num::select`];
//! - the functions here ([`Num::sin_cos`], [`Num::wrap_angle`], [`Num::floor`]) instead
//!   of `f32::sin`, `rem_euclid` and other calls into libm, which run one lane at a time
//!   (`floor` is one instruction on AVX2 and AVX-512, a libm call on the SSE2 baseline);
//! - constants on the right: `x * 2.0`, `x + DT` (an `R` times a [`Real`]);
//! - multiply-adds as [`Num::mul_add`]: `v.mul_add(DT, x)` for `x + v * DT` is one
//!   instruction and one rounding, where Rust keeps the written form as two;
//! - `#[inline(always)]` on the model's `step` and `stage`: the planner compiles its
//!   rollouts for the CPU's widest vector unit at run time ([`crate::VectorUnit`]), and
//!   only code inlined into them gets it.
//!
//! Where a model needs something these do not offer: a libm function goes lane by lane
//! through [`Num::map`] (correct, but without SIMD); hand-tuned code on [`Lanes`] (a
//! table lookup, bit tricks) serves the generic model through [`Num::to_lanes`] and
//! [`Num::from_lanes`], a scalar being a broadcast lane.

use std::fmt::Debug;
use std::ops::{
    Add, AddAssign, BitAnd, BitAndAssign, BitOr, BitOrAssign, Deref, DerefMut, Div, DivAssign, Mul,
    MulAssign, Neg, Not, Sub, SubAssign,
};

use crate::{Real, fastmath};

/// Samples rolled out together: the planner keeps them in structure-of-arrays layout,
/// `x[i][l]` being entry i of lane l, so a loop over lanes vectorises.
pub const LANES: usize = 16;

/// A number for a model's arithmetic: [`Real`] for one sample, [`Lanes`] for
/// [`LANES`] samples at once. See the [module docs](self).
///
/// ```
/// use tmppi::{Lanes, Num, Real};
///
/// // One function for both: a clamped speed, branch-free.
/// fn speed<R: Num>(vx: R, vy: R) -> R {
///     (vx.square() + vy.square()).sqrt().min(3.0)
/// }
/// assert_eq!(speed(3.0 as Real, 4.0), 3.0);
/// let lanes = speed(Lanes::from_fn(|l| l as Real * 0.1), Lanes::splat(0.0));
/// assert_eq!(lanes.lane(5), speed(0.5 as Real, 0.0));
/// ```
pub trait Num:
    Copy
    + Debug
    + Send
    + Sync
    + 'static
    + From<Real>
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Add<Real, Output = Self>
    + Sub<Real, Output = Self>
    + Mul<Real, Output = Self>
    + Div<Real, Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
{
    /// One flag per lane: `bool` for [`Real`], [`Mask`] for [`Lanes`].
    type Mask: Flags;

    /// How many samples one value holds: 1 or [`LANES`].
    const WIDTH: usize;

    /// Every lane `x`.
    fn splat(x: Real) -> Self;

    /// Lane l is `f(l)`.
    fn from_fn(f: impl FnMut(usize) -> Real) -> Self;

    /// Lane `l` (`l` < [`Num::WIDTH`]).
    fn lane(self, l: usize) -> Real;

    /// The value as [`Lanes`]: itself for `Lanes`, a [`Real`] broadcast to every lane.
    fn to_lanes(self) -> Lanes;

    /// The value from [`Lanes`]: itself for `Lanes`, lane 0 for a [`Real`]. With
    /// [`Num::to_lanes`], lane code written by hand serves the generic model:
    /// `R::from_lanes(lane_code(x.to_lanes()))`.
    fn from_lanes(lanes: Lanes) -> Self;

    /// `f` of every lane (not vectorised unless `f` is branch-free and inlined).
    #[inline(always)]
    fn map(self, mut f: impl FnMut(Real) -> Real) -> Self {
        Self::from_fn(|l| f(self.lane(l)))
    }

    /// self < other, per lane (false for NaN).
    fn lt(self, other: impl Into<Self>) -> Self::Mask;
    /// self ≤ other, per lane (false for NaN).
    fn le(self, other: impl Into<Self>) -> Self::Mask;
    /// self > other, per lane (false for NaN).
    fn gt(self, other: impl Into<Self>) -> Self::Mask;
    /// self ≥ other, per lane (false for NaN).
    fn ge(self, other: impl Into<Self>) -> Self::Mask;

    /// Per lane, `yes` where `mask` is set, else `no`.
    fn select(mask: Self::Mask, yes: impl Into<Self>, no: impl Into<Self>) -> Self;

    /// self · a + b with one rounding (IEEE's fused multiply-add, [`f32::mul_add`]): one
    /// instruction on AVX2, AVX-512 and NEON, and libm's `fmaf` on the SSE2 baseline
    /// (slow there, the same bits). Rust never fuses a written `x * a + b` (two
    /// roundings), so a model's multiply-adds run as two instructions unless written so.
    fn mul_add(self, a: impl Into<Self>, b: impl Into<Self>) -> Self;
    /// |x|.
    fn abs(self) -> Self;
    /// √x (IEEE, exact rounding).
    fn sqrt(self) -> Self;
    /// `other` where it is less than `self`, else `self`: a compare and a select, the
    /// same in every lane and path (unlike [`f32::min`], whose choice between −0 and +0
    /// differs between scalar and vector code). A NaN `other` is ignored, a NaN `self`
    /// kept.
    #[inline(always)]
    fn min(self, other: impl Into<Self>) -> Self {
        let other = other.into();
        Self::select(other.lt(self), other, self)
    }
    /// `other` where it is greater than `self`, else `self` (NaN as in [`Num::min`]).
    #[inline(always)]
    fn max(self, other: impl Into<Self>) -> Self {
        let other = other.into();
        Self::select(other.gt(self), other, self)
    }
    /// x limited to [lo, hi] ([`f32::clamp`]: NaN stays NaN; panics when lo > hi or a
    /// bound is NaN).
    fn clamp(self, lo: Real, hi: Real) -> Self;
    /// ⌊x⌋, exactly (`f32::floor`).
    fn floor(self) -> Self;
    /// (sin x, cos x) ([`fastmath::sin_cos`]: error below 3·10⁻⁷ for |x| ≤ 10⁴).
    fn sin_cos(self) -> (Self, Self);
    /// The angle in [−π, π) ([`fastmath::wrap_angle`]).
    fn wrap_angle(self) -> Self;

    /// e^x ([`fastmath::exp`]), lane by lane.
    #[inline(always)]
    fn exp(self) -> Self {
        self.map(fastmath::exp)
    }

    /// ln x ([`fastmath::ln`]), lane by lane.
    #[inline(always)]
    fn ln(self) -> Self {
        self.map(fastmath::ln)
    }

    /// tanh x ([`fastmath::tanh`]), lane by lane.
    #[inline(always)]
    fn tanh(self) -> Self {
        self.map(fastmath::tanh)
    }

    /// atan2(self, x): the angle of (x, self) ([`fastmath::atan2`]), lane by lane.
    #[inline(always)]
    fn atan2(self, x: Self) -> Self {
        Self::from_fn(|l| fastmath::atan2(self.lane(l), x.lane(l)))
    }

    /// tan x = sin x / cos x ([`Num::sin_cos`]).
    #[inline(always)]
    fn tan(self) -> Self {
        let (s, c) = self.sin_cos();
        s / c
    }

    /// sin x ([`Num::sin_cos`]).
    #[inline(always)]
    fn sin(self) -> Self {
        self.sin_cos().0
    }
    /// cos x ([`Num::sin_cos`]).
    #[inline(always)]
    fn cos(self) -> Self {
        self.sin_cos().1
    }
    /// x².
    #[inline(always)]
    fn square(self) -> Self {
        self * self
    }
}

/// Per-lane flags of a [`Num`]: and, or, not, and a look at the lanes.
pub trait Flags:
    Copy
    + Debug
    + Send
    + Sync
    + 'static
    + BitAnd<Output = Self>
    + BitOr<Output = Self>
    + Not<Output = Self>
    + BitAndAssign
    + BitOrAssign
{
    /// Every lane `b`.
    fn splat(b: bool) -> Self;
    /// Lane `l`.
    fn lane(self, l: usize) -> bool;
    /// Whether any lane is set.
    fn any(self) -> bool;
    /// The flags as a [`Mask`] (a `bool` broadcast to every lane).
    fn to_mask(self) -> Mask;
    /// The flags from a [`Mask`] (lane 0 for a `bool`).
    fn from_mask(mask: Mask) -> Self;
}

impl Flags for bool {
    #[inline(always)]
    fn splat(b: bool) -> Self {
        b
    }
    #[inline(always)]
    fn lane(self, _l: usize) -> bool {
        self
    }
    #[inline(always)]
    fn any(self) -> bool {
        self
    }
    #[inline(always)]
    fn to_mask(self) -> Mask {
        Flags::splat(self)
    }
    #[inline(always)]
    fn from_mask(mask: Mask) -> Self {
        mask.lane(0)
    }
}

impl Num for Real {
    type Mask = bool;
    const WIDTH: usize = 1;

    #[inline(always)]
    fn splat(x: Real) -> Self {
        x
    }
    #[inline(always)]
    fn from_fn(mut f: impl FnMut(usize) -> Real) -> Self {
        f(0)
    }
    #[inline(always)]
    fn lane(self, _l: usize) -> Real {
        self
    }
    #[inline(always)]
    fn to_lanes(self) -> Lanes {
        self.into()
    }
    #[inline(always)]
    fn from_lanes(lanes: Lanes) -> Self {
        lanes.0[0]
    }
    #[inline(always)]
    fn lt(self, other: impl Into<Self>) -> bool {
        self < other.into()
    }
    #[inline(always)]
    fn le(self, other: impl Into<Self>) -> bool {
        self <= other.into()
    }
    #[inline(always)]
    fn gt(self, other: impl Into<Self>) -> bool {
        self > other.into()
    }
    #[inline(always)]
    fn ge(self, other: impl Into<Self>) -> bool {
        self >= other.into()
    }
    #[inline(always)]
    fn select(mask: bool, yes: impl Into<Self>, no: impl Into<Self>) -> Self {
        if mask { yes.into() } else { no.into() }
    }
    #[inline(always)]
    fn mul_add(self, a: impl Into<Self>, b: impl Into<Self>) -> Self {
        Real::mul_add(self, a.into(), b.into())
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Real::abs(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Real::sqrt(self)
    }
    #[inline(always)]
    fn clamp(self, lo: Real, hi: Real) -> Self {
        Real::clamp(self, lo, hi)
    }
    #[inline(always)]
    fn floor(self) -> Self {
        Real::floor(self)
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        fastmath::sin_cos(self)
    }
    #[inline(always)]
    fn wrap_angle(self) -> Self {
        fastmath::wrap_angle(self)
    }
}

/// `[f(0), …, f(LANES − 1)]` as a plain loop, which always inlines (the standard
/// library's `array::from_fn` and `map` may not, and code that is not inlined into the
/// planner's rollouts misses their vector unit: see [`crate::VectorUnit`]).
#[inline(always)]
pub(crate) fn each<T: Copy + Default>(mut f: impl FnMut(usize) -> T) -> [T; LANES] {
    let mut out = [T::default(); LANES];
    for (l, o) in out.iter_mut().enumerate() {
        *o = f(l);
    }
    out
}

/// [`LANES`] values, one per sample; every operation works lane by lane.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Lanes(pub [Real; LANES]);

/// One flag per lane (a [`Lanes`] comparison). Stored as 1.0 (set) or 0.0 in float
/// lanes, with `|` a maximum and `&` a minimum: integer masks (or `bool`s) tempt the
/// compiler to vectorise a loop of `hit |= …` across its iterations instead of across
/// the lanes, which is slower.
///
/// The field is private, so every lane is exactly 0.0 or 1.0 (never −0, NaN or anything
/// else), which `!`, `&`, `|` and `select` rely on.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Mask([Real; LANES]);

/// 1.0 for true, 0.0 for false.
#[inline(always)]
fn flag(b: bool) -> Real {
    if b { 1.0 } else { 0.0 }
}

impl Lanes {
    /// Every lane 0.
    pub const ZERO: Self = Self([0.0; LANES]);

    /// `f` of every pair of lanes.
    #[inline(always)]
    fn zip(self, other: Self, f: impl Fn(Real, Real) -> Real) -> Self {
        Self(each(|l| f(self.0[l], other.0[l])))
    }

    /// `f` of every pair of lanes, as a mask.
    #[inline(always)]
    fn compare(self, other: Self, f: impl Fn(Real, Real) -> bool) -> Mask {
        Mask(each(|l| flag(f(self.0[l], other.0[l]))))
    }
}

impl Deref for Lanes {
    type Target = [Real; LANES];
    #[inline(always)]
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl DerefMut for Lanes {
    #[inline(always)]
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

impl From<Real> for Lanes {
    #[inline(always)]
    fn from(x: Real) -> Self {
        Self([x; LANES])
    }
}

/// The binary operators of [`Lanes`], with another `Lanes` or a [`Real`] on the right,
/// and their assigning forms.
macro_rules! lane_operators {
    ($($op:ident $method:ident $assign:ident $assign_method:ident)*) => {$(
        impl $op for Lanes {
            type Output = Self;
            #[inline(always)]
            fn $method(self, other: Self) -> Self {
                self.zip(other, |a, b| $op::$method(a, b))
            }
        }
        impl $op<Real> for Lanes {
            type Output = Self;
            #[inline(always)]
            fn $method(self, other: Real) -> Self {
                self.zip(other.into(), |a, b| $op::$method(a, b))
            }
        }
        impl $assign for Lanes {
            #[inline(always)]
            fn $assign_method(&mut self, other: Self) {
                *self = $op::$method(*self, other);
            }
        }
        impl $assign<Real> for Lanes {
            #[inline(always)]
            fn $assign_method(&mut self, other: Real) {
                *self = $op::$method(*self, other);
            }
        }
    )*};
}

lane_operators! {
    Add add AddAssign add_assign
    Sub sub SubAssign sub_assign
    Mul mul MulAssign mul_assign
    Div div DivAssign div_assign
}

impl Neg for Lanes {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Self(each(|l| -self.0[l]))
    }
}

impl Num for Lanes {
    type Mask = Mask;
    const WIDTH: usize = LANES;

    #[inline(always)]
    fn splat(x: Real) -> Self {
        x.into()
    }
    #[inline(always)]
    fn from_fn(f: impl FnMut(usize) -> Real) -> Self {
        Self(each(f))
    }
    #[inline(always)]
    fn lane(self, l: usize) -> Real {
        self.0[l]
    }
    #[inline(always)]
    fn to_lanes(self) -> Lanes {
        self
    }
    #[inline(always)]
    fn from_lanes(lanes: Lanes) -> Self {
        lanes
    }
    #[inline(always)]
    fn lt(self, other: impl Into<Self>) -> Mask {
        self.compare(other.into(), |a, b| a < b)
    }
    #[inline(always)]
    fn le(self, other: impl Into<Self>) -> Mask {
        self.compare(other.into(), |a, b| a <= b)
    }
    #[inline(always)]
    fn gt(self, other: impl Into<Self>) -> Mask {
        self.compare(other.into(), |a, b| a > b)
    }
    #[inline(always)]
    fn ge(self, other: impl Into<Self>) -> Mask {
        self.compare(other.into(), |a, b| a >= b)
    }
    #[inline(always)]
    fn select(mask: Mask, yes: impl Into<Self>, no: impl Into<Self>) -> Self {
        let (yes, no) = (yes.into(), no.into());
        Self(each(|l| if mask.0[l] != 0.0 { yes.0[l] } else { no.0[l] }))
    }
    #[inline(always)]
    fn mul_add(self, a: impl Into<Self>, b: impl Into<Self>) -> Self {
        let (a, b) = (a.into(), b.into());
        Self(each(|l| self.0[l].mul_add(a.0[l], b.0[l])))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Self(each(|l| self.0[l].abs()))
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Self(each(|l| self.0[l].sqrt()))
    }
    #[inline(always)]
    fn clamp(self, lo: Real, hi: Real) -> Self {
        Self(each(|l| self.0[l].clamp(lo, hi)))
    }
    #[inline(always)]
    fn floor(self) -> Self {
        Self(each(|l| self.0[l].floor()))
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let mut s = Self::ZERO;
        let mut c = Self::ZERO;
        for l in 0..LANES {
            (s.0[l], c.0[l]) = fastmath::sin_cos(self.0[l]);
        }
        (s, c)
    }
    #[inline(always)]
    fn wrap_angle(self) -> Self {
        Self(each(|l| fastmath::wrap_angle(self.0[l])))
    }
}

impl Mask {
    /// Lane l set where `f(l)`.
    #[inline(always)]
    pub fn from_fn(mut f: impl FnMut(usize) -> bool) -> Self {
        Self(each(|l| flag(f(l))))
    }

    /// The flags as `bool`s.
    #[inline(always)]
    pub fn to_bools(self) -> [bool; LANES] {
        each(|l| self.0[l] != 0.0)
    }
}

/// The bitwise operators of [`Mask`] and their assigning forms.
macro_rules! mask_operators {
    ($($op:ident $method:ident $assign:ident $assign_method:ident $f:expr)*) => {$(
        impl $op for Mask {
            type Output = Self;
            #[inline(always)]
            fn $method(self, other: Self) -> Self {
                Self(each(|l| $f(self.0[l], other.0[l])))
            }
        }
        impl $assign for Mask {
            #[inline(always)]
            fn $assign_method(&mut self, other: Self) {
                *self = $op::$method(*self, other);
            }
        }
    )*};
}

mask_operators! {
    BitAnd bitand BitAndAssign bitand_assign |a: Real, b: Real| if b < a { b } else { a }
    BitOr bitor BitOrAssign bitor_assign |a: Real, b: Real| if b > a { b } else { a }
}

impl Not for Mask {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        Self(each(|l| 1.0 - self.0[l]))
    }
}

impl Flags for Mask {
    #[inline(always)]
    fn splat(b: bool) -> Self {
        Self([flag(b); LANES])
    }
    #[inline(always)]
    fn lane(self, l: usize) -> bool {
        self.0[l] != 0.0
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.0.iter().any(|&x| x != 0.0)
    }
    #[inline(always)]
    fn to_mask(self) -> Mask {
        self
    }
    #[inline(always)]
    fn from_mask(mask: Mask) -> Self {
        mask
    }
}

/// The cost of one stage of a rollout and whether its state collides (for the
/// diagnostics' share of colliding samples): what [`crate::Cost::stage`] returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage<R: Num> {
    /// The stage cost c(x_{t+1}, u_t, t).
    pub cost: R,
    /// Where the state collides.
    pub collided: R::Mask,
}

impl<R: Num> Stage<R> {
    /// A stage cost without collisions.
    #[inline(always)]
    pub fn new(cost: R) -> Self {
        Self {
            cost,
            collided: Flags::splat(false),
        }
    }

    /// A stage cost and where it collides.
    #[inline(always)]
    pub fn with_collision(cost: R, collided: R::Mask) -> Self {
        Self { cost, collided }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every operation on lanes is the scalar operation on each lane, bit for bit.
    #[test]
    fn lanes_are_the_scalar_operations_lane_by_lane() {
        let x = [-7.3, -1.0, -0.0, 0.4, 1.5, 3.2, 100.0, Real::NAN];
        let y = [2.0, -1.0, 0.0, 0.5, -1.5, 3.2, -0.1, 1.0];
        let xs = Lanes::from_fn(|l| x[l % 8] * (1 + l / 8) as Real);
        let ys = Lanes::from_fn(|l| y[l % 8] - (l / 8) as Real);
        let same = |a: Real, b: Real| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        for l in 0..LANES {
            let (x, y) = (xs[l], ys[l]);
            let pairs = [
                ((xs + ys)[l], x + y),
                ((xs - ys)[l], x - y),
                ((xs * ys)[l], x * y),
                ((xs / ys)[l], x / y),
                ((xs * 2.5)[l], x * 2.5),
                ((-xs)[l], -x),
                (xs.abs()[l], Num::abs(x)),
                (xs.sqrt()[l], Num::sqrt(x)),
                (xs.min(ys)[l], Num::min(x, y)),
                (xs.max(ys)[l], Num::max(x, y)),
                (xs.clamp(-1.0, 1.0)[l], Num::clamp(x, -1.0, 1.0)),
                (xs.floor()[l], Num::floor(x)),
                (xs.sin_cos().0[l], Num::sin(x)),
                (xs.sin_cos().1[l], Num::cos(x)),
                (xs.wrap_angle()[l], Num::wrap_angle(x)),
                (
                    Lanes::select(xs.lt(ys), xs, ys)[l],
                    Real::select(x.lt(y), x, y),
                ),
            ];
            for (i, (lane, scalar)) in pairs.into_iter().enumerate() {
                assert!(
                    same(lane, scalar),
                    "operation {i}, lane {l}: {lane} vs {scalar}"
                );
            }
            assert_eq!(xs.le(ys).lane(l), x.le(y));
            assert_eq!(xs.gt(ys).lane(l), x.gt(y));
            assert_eq!(xs.ge(ys).lane(l), x.ge(y));
            assert_eq!((xs.lt(ys) | xs.gt(ys)).lane(l), x.lt(y) | x.gt(y));
            assert_eq!((!xs.lt(ys) & xs.le(ys)).lane(l), x == y);
        }
        assert!(xs.ge(200.0).any() && !xs.gt(200.0).any());
        // The bridges to hand-written lane code: a scalar is a broadcast lane.
        assert_eq!(Real::from_lanes(2.5.to_lanes()), 2.5);
        assert_eq!(Lanes::from_lanes(ys.to_lanes()), ys);
        assert!(bool::from_mask(true.to_mask()) && !bool::from_mask(false.to_mask()));
        assert_eq!(Mask::from_mask(xs.lt(ys).to_mask()), xs.lt(ys));
    }
}
