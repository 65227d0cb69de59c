//! Branch-free `sin_cos` and `wrap_angle` that the compiler can vectorise.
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
}
