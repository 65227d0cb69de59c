//! Branch-free `sin_cos` and `wrap_angle` that the compiler can vectorise, and `exp`,
//! `ln`, `tanh` and `atan2` in plain `f32` arithmetic (no libm call), so that a lane
//! computes bit for bit what one sample does on every vector unit.
//!
//! The standard library's `f32::sin_cos` is a call into libm, one lane at a time, so a
//! loop over samples that uses it cannot be vectorised. These versions are straight-line
//! arithmetic (the same operations for every input, selects instead of branches), so a
//! loop over [`crate::LANES`] samples compiles to SIMD instructions, and a scalar call
//! gives bit for bit the same result as a lane.
//!
//! - [`sin_cos`] reduces x to r = x − qπ/2 with |r| ≤ π/4 (q = round(2x/π) by the
//!   1.5·2²³ trick, Cody–Waite with three parts of π/2) and evaluates Taylor polynomials
//!   of degree 9 and 10 there. The absolute error is below 3·10⁻⁷ for |x| ≤ 10⁴
//!   (measured in the tests); beyond that the reduction loses accuracy but the result
//!   stays in [−1, 1]. NaN and ±∞ give NaN.
//! - [`wrap_angle`] maps an angle into [−π, π) with one `f32::floor`, which is exact
//!   everywhere and one rounding instruction in the planner's AVX2 and AVX-512 paths
//!   (the SSE2 baseline calls libm for it).
//!
//! ```
//! use tmppi::fastmath::{sin_cos, wrap_angle};
//! let (s, c) = sin_cos(1.0);
//! assert!((s - 1.0f32.sin()).abs() < 1e-6 && (c - 1.0f32.cos()).abs() < 1e-6);
//! assert_eq!(wrap_angle(4.0), 4.0 - std::f32::consts::TAU);
//! ```

use crate::Real;

/// π/2 in three parts whose leading ones have few bits, so q·part is exact for the
/// quadrant counts q that occur (Cody–Waite reduction).
const PIO2_1: Real = 1.570_312_5;
const PIO2_2: Real = 4.837_513e-4;
const PIO2_3: Real = 7.549_79e-8;

/// (sin r, cos r) for |r| ≤ π/4: Taylor polynomials of degree 9 and 10, evaluated in
/// powers of r⁴ (Estrin's scheme: a shorter chain of dependent operations than Horner's).
#[inline(always)]
pub(crate) fn sin_cos_reduced(r: Real) -> (Real, Real) {
    let r2 = r * r;
    let r4 = r2 * r2;
    let sin = (r * r2).mul_add(
        r4.mul_add(
            r2.mul_add(1.0 / 362_880.0, -1.0 / 5040.0),
            r2.mul_add(1.0 / 120.0, -1.0 / 6.0),
        ),
        r,
    );
    let cos = r2.mul_add(
        r4.mul_add(
            r4.mul_add(-1.0 / 3_628_800.0, r2.mul_add(1.0 / 40_320.0, -1.0 / 720.0)),
            r2.mul_add(1.0 / 24.0, -0.5),
        ),
        1.0,
    );
    (sin, cos)
}

/// (sin φ, cos φ) for φ = θ + q·π/2, given (sin θ, cos θ) and the quadrant q (mod 4).
#[inline(always)]
pub(crate) fn rotate_quadrant(sin: Real, cos: Real, q: u32) -> (Real, Real) {
    // q = 1: (cos, −sin); q = 2: (−sin, −cos); q = 3: (−cos, sin). The signs are flipped
    // on the bits: bit 1 of q negates the sine, bit 0 xor bit 1 the cosine.
    let (s, c) = if q & 1 == 1 { (cos, sin) } else { (sin, cos) };
    let sin_sign = (q & 2) << 30;
    let cos_sign = ((q ^ (q >> 1)) & 1) << 31;
    (
        Real::from_bits(s.to_bits() ^ sin_sign),
        Real::from_bits(c.to_bits() ^ cos_sign),
    )
}

/// 1.5·2²³: adding it rounds any |y| < 2²² to the nearest integer, whose low bits then
/// sit at the bottom of the mantissa.
const ROUNDING: Real = 12_582_912.0;

/// (sin x, cos x), branch-free (see the module docs for the accuracy).
#[inline(always)]
pub fn sin_cos(x: Real) -> (Real, Real) {
    // q = round(2x/π); its low two bits (the quadrant) are the mantissa's low bits.
    let shifted = x.mul_add(std::f32::consts::FRAC_2_PI, ROUNDING);
    let quadrant = shifted.to_bits() & 3;
    let q = shifted - ROUNDING;
    let r = (-q).mul_add(PIO2_3, (-q).mul_add(PIO2_2, (-q).mul_add(PIO2_1, x)));
    // |r| ≤ π/4 up to rounding unless x is so large that the reduction failed; keep the
    // polynomials in range then (NaN fails the comparison and stays NaN).
    let r = if r.abs() > 1.0 { 0.0 } else { r };
    let (s, c) = sin_cos_reduced(r);
    rotate_quadrant(s, c, quadrant)
}

/// wrap(a) = ((a + π) mod 2π) − π, in [−π, π); branch-free, so loops over lanes
/// vectorise.
#[inline(always)]
pub fn wrap_angle(a: Real) -> Real {
    use std::f32::consts::{PI, TAU};
    let turns = ((a + PI) * (1.0 / TAU)).floor();
    let w = (-turns).mul_add(TAU, a);
    // Rounding can leave w a hair outside [−π, π).
    let w = if w >= PI { w - TAU } else { w };
    if w < -PI { w + TAU } else { w }
}

/// e^x: x = k ln 2 + r with |r| ≤ ln 2 / 2 (ln 2 in two parts), a degree-6 Taylor
/// polynomial of e^r, scaled by 2^k through the exponent bits. Relative error below
/// 4·10⁻⁷; x > 88.72 gives +∞, x < −87.33 gives 0 (no subnormals), NaN gives NaN.
#[inline(always)]
pub fn exp(x: Real) -> Real {
    const LN2_HI: Real = 0.693_145_75;
    const LN2_LO: Real = 1.428_606_8e-6;
    if x.is_nan() {
        return x;
    }
    if x > 88.72 {
        return Real::INFINITY;
    }
    if x < -87.33 {
        return 0.0;
    }
    let k = (x * std::f32::consts::LOG2_E + ROUNDING) - ROUNDING;
    let r = k.mul_add(-LN2_LO, k.mul_add(-LN2_HI, x));
    let p = r.mul_add(
        r.mul_add(
            r.mul_add(
                r.mul_add(
                    r.mul_add(r.mul_add(1.0 / 720.0, 1.0 / 120.0), 1.0 / 24.0),
                    1.0 / 6.0,
                ),
                0.5,
            ),
            1.0,
        ),
        1.0,
    );
    // 2^k in two halves, so that k = 128 (x just below 88.72) stays finite in between.
    let half = (k as i32) / 2;
    let scale = |e: i32| Real::from_bits(((e + 127) as u32) << 23);
    p * scale(half) * scale(k as i32 - half)
}

/// ln x: x = 2^e m with m in [√½, √2), ln m = 2 atanh s for s = (m − 1)/(m + 1) (odd
/// series to s¹¹), plus e ln 2. Relative error below 4·10⁻⁷ away from x = 1, absolute
/// below 2·10⁻⁸ near it; 0 gives −∞, a negative x or NaN gives NaN, +∞ gives +∞.
#[inline(always)]
pub fn ln(x: Real) -> Real {
    if x.is_nan() || x < 0.0 {
        return Real::NAN;
    }
    if x == 0.0 {
        return Real::NEG_INFINITY;
    }
    if x == Real::INFINITY {
        return x;
    }
    // Subnormals scaled up first, so that the exponent bits read right.
    let (x, bias) = if x < Real::MIN_POSITIVE {
        (x * 16_777_216.0, 24)
    } else {
        (x, 0)
    };
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127 - bias;
    let mut m = Real::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    if m > std::f32::consts::SQRT_2 {
        m *= 0.5;
        e += 1;
    }
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = s2.mul_add(
        s2.mul_add(
            s2.mul_add(
                s2.mul_add(s2.mul_add(1.0 / 11.0, 1.0 / 9.0), 1.0 / 7.0),
                1.0 / 5.0,
            ),
            1.0 / 3.0,
        ),
        1.0,
    );
    let ln_m = (s + s) * series;
    (e as Real).mul_add(std::f32::consts::LN_2, ln_m)
}

/// tanh x: for |x| < 0.625 an odd minimax polynomial (Cephes' `tanhf`), else
/// 1 − 2/(e^{2|x|} + 1) with the sign of x. Error below 4·10⁻⁷; ±∞ gives ±1.
#[inline(always)]
pub fn tanh(x: Real) -> Real {
    let a = x.abs();
    if a < 0.625 {
        let z = x * x;
        let p = z.mul_add(
            z.mul_add(
                z.mul_add(z.mul_add(-5.704_988_7e-3, 2.063_909e-2), -5.373_971_6e-2),
                1.333_144_2e-1,
            ),
            -3.333_328e-1,
        );
        return (p * z).mul_add(x, x);
    }
    if a > 9.0 {
        return Real::copysign(1.0, x);
    }
    Real::copysign(1.0 - 2.0 / (exp(a + a) + 1.0), x)
}

/// atan2(y, x) in (−π, π]: atan of the smaller ratio by Cephes' `atanf` reduction and
/// polynomial, then the quadrant. Error below 4·10⁻⁷ rad; atan2(±0, ±0) follows libm.
#[inline(always)]
pub fn atan2(y: Real, x: Real) -> Real {
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    if x.is_nan() || y.is_nan() {
        return Real::NAN;
    }
    if y == 0.0 {
        // ±0 by the signs, as libm: atan2(±0, +x) = ±0, atan2(±0, −x) = ±π.
        return if x.is_sign_negative() {
            Real::copysign(PI, y)
        } else {
            y
        };
    }
    if x == 0.0 {
        return Real::copysign(FRAC_PI_2, y);
    }
    if y.is_infinite() {
        let angle = match (x.is_infinite(), x < 0.0) {
            (true, true) => 3.0 * FRAC_PI_4,
            (true, false) => FRAC_PI_4,
            (false, _) => FRAC_PI_2,
        };
        return Real::copysign(angle, y);
    }
    if x.is_infinite() {
        return if x < 0.0 {
            Real::copysign(PI, y)
        } else {
            Real::copysign(0.0, y)
        };
    }
    let t = (y / x).abs();
    let (base, t) = if t > 2.414_213_6 {
        (FRAC_PI_2, -1.0 / t)
    } else if t > 0.414_213_57 {
        (FRAC_PI_4, (t - 1.0) / (t + 1.0))
    } else {
        (0.0, t)
    };
    let z = t * t;
    let p = z.mul_add(
        z.mul_add(z.mul_add(8.053_744_5e-2, -1.387_768_6e-1), 1.997_771_1e-1),
        -3.333_295e-1,
    );
    let atan = base + (p * z).mul_add(t, t);
    // The angle of (|x|, |y|) placed in the quadrant of (x, y).
    let folded = if x < 0.0 { PI - atan } else { atan };
    Real::copysign(folded, y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_is_accurate() {
        let mut worst: f64 = 0.0;
        let n = 400_000;
        for i in 0..=n {
            let x = -10_000.0 + 20_000.0 * i as f64 / n as f64;
            let (s, c) = sin_cos(x as Real);
            let xf = f64::from(x as Real);
            worst = worst
                .max((f64::from(s) - xf.sin()).abs())
                .max((f64::from(c) - xf.cos()).abs());
        }
        assert!(worst < 3e-7, "worst error {worst}");
        let mut near: f64 = 0.0;
        for i in 0..=100_000 {
            let x = -7.0 + 14.0 * i as f64 / 100_000.0;
            let (s, c) = sin_cos(x as Real);
            let xf = f64::from(x as Real);
            near = near
                .max((f64::from(s) - xf.sin()).abs())
                .max((f64::from(c) - xf.cos()).abs());
        }
        assert!(near < 1.5e-7, "worst error near 0: {near}");
        assert!(sin_cos(Real::NAN).0.is_nan() && sin_cos(Real::INFINITY).1.is_nan());
        let (s, c) = sin_cos(1e30);
        assert!(s.abs() <= 1.0 && c.abs() <= 1.0);
    }

    #[test]
    fn wrap_is_in_range_and_keeps_the_angle() {
        use std::f32::consts::{PI, TAU};
        for a in [-10.0, -PI, -1.0, 0.0, 1.0, PI, 3.2, 7.0, 100.0] {
            let w = wrap_angle(a);
            assert!((-PI..PI).contains(&w), "{a} -> {w}");
            let turns = (a - w) / TAU;
            assert!((turns - turns.round()).abs() < 1e-4, "{a} -> {w}");
        }
        assert_eq!(wrap_angle(PI), -PI);
    }

    /// The largest relative error of `f` against `reference` (in f64) over `xs`, where
    /// the reference's magnitude is at least `floor` (below it, the absolute error).
    fn worst(
        xs: impl Iterator<Item = Real>,
        f: impl Fn(Real) -> Real,
        reference: impl Fn(f64) -> f64,
        floor: f64,
    ) -> f64 {
        xs.map(|x| {
            let (got, want) = (f(x) as f64, reference(x as f64));
            (got - want).abs() / want.abs().max(floor)
        })
        .fold(0.0, f64::max)
    }

    fn grid(lo: Real, hi: Real, n: usize) -> impl Iterator<Item = Real> {
        (0..=n).map(move |i| lo + (hi - lo) * i as Real / n as Real)
    }

    #[test]
    fn exp_ln_tanh_and_atan2_are_within_their_stated_error_of_libm() {
        let e = worst(grid(-87.0, 88.0, 200_000), exp, f64::exp, 0.0);
        assert!(e < 4e-7, "exp: {e:e}");
        let l = worst(
            grid(1e-30, 1e30, 200_000).chain(grid(1e-6, 10.0, 200_000)),
            ln,
            f64::ln,
            1.0,
        );
        assert!(l < 4e-7, "ln: {l:e}");
        let t = worst(grid(-12.0, 12.0, 200_000), tanh, f64::tanh, 1e-30);
        assert!(t < 4e-7, "tanh: {t:e}");
        let mut a: f64 = 0.0;
        for i in 0..400 {
            for j in 0..400 {
                let (y, x) = (-20.0 + 0.1 * i as Real, -20.0 + 0.1 * j as Real + 0.05);
                a = a.max((atan2(y, x) as f64 - (y as f64).atan2(x as f64)).abs());
            }
        }
        assert!(a < 4e-7, "atan2: {a:e} rad");
        // The edges, as libm has them.
        assert_eq!((exp(Real::NEG_INFINITY), exp(100.0)), (0.0, Real::INFINITY));
        assert!(exp(Real::NAN).is_nan() && ln(-1.0).is_nan() && ln(Real::NAN).is_nan());
        assert_eq!(
            (ln(0.0), ln(Real::INFINITY)),
            (Real::NEG_INFINITY, Real::INFINITY)
        );
        assert_eq!(
            (tanh(Real::INFINITY), tanh(Real::NEG_INFINITY), tanh(0.0)),
            (1.0, -1.0, 0.0)
        );
        for (y, x) in [
            (0.0, 1.0),
            (-0.0, -1.0),
            (1.0, 0.0),
            (Real::INFINITY, -Real::INFINITY),
            (-2.0, Real::INFINITY),
        ] {
            assert_eq!(
                atan2(y, x).to_bits(),
                y.atan2(x).to_bits(),
                "atan2({y}, {x})"
            );
        }
    }
}
