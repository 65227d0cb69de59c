//! The MPPI weights w_k = exp(−(S_k − min S)/λ) / Σ_j exp(−(S_j − min S)/λ), a block
//! of [`LANES`] samples at a time.
//!
//! Block b is weighed on its own, against its own minimum m_b: e_k = exp(−(S_k − m_b)/λ)
//! and Z_b = Σ_{k∈b} e_k. Combining the blocks then needs only these shares: with
//! m = min_b m_b, s_b = exp(−(m_b − m)/λ) and Z = Σ_b s_b Z_b, the weight of sample k in
//! block b is w_k = e_k · c_b with c_b = s_b / Z, which is the formula above (the factors
//! multiply to exp(−(S_k − m)/λ) / Z). So the planner weighs a block, and takes its
//! weighted sum of samples Σ_{k∈b} e_k V_k, in the parallel section that rolled it
//! out, on the same thread (after that thread's run of blocks); what is left for after
//! all the blocks is a sum over blocks, not over samples. The blocks are the rollouts' lane
//! blocks, and every sum runs in a fixed order, so neither the thread count nor the
//! vector unit changes a bit.

use std::ops::Add;

use crate::simd::{Dispatch, Kernel};
use crate::{LANES, Lanes, Num, Real, VectorUnit};

/// Summary of one weighting: what the diagnostics report.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WeightStats {
    /// Number of samples whose cost is finite (the others get weight zero).
    pub finite: usize,
    /// Smallest finite cost (`inf` if there is none).
    pub min_cost: Real,
    /// Mean of the finite costs (`NaN` if there is none).
    pub mean_cost: Real,
    /// Effective sample size 1 / Σ w_k² (0 if there is no finite cost).
    pub effective_sample_size: Real,
}

/// Writes the normalised weights of `costs` at temperature `temperature` into `weights`.
///
/// The minimum finite cost is subtracted before exponentiating, so the weights stay
/// finite even when every cost is huge; non-finite costs get weight zero. If no cost is
/// finite, every weight is zero and `finite == 0` in the returned stats.
///
/// The work runs in blocks of [`LANES`] costs (see the [module docs](self)), compiled
/// for the CPU's widest vector unit ([`Dispatch`]): exp is a branch-free polynomial
/// ([`exp_nonpositive`]) and the sums are f64, added in a fixed order, so every unit
/// gives the same bits, and the planner's weights are these. Allocates one block share
/// per 16 costs (the planner's own buffers are allocated once).
///
/// # Panics
/// If `costs` and `weights` differ in length.
pub fn softmax_weights(costs: &[Real], temperature: Real, weights: &mut [Real]) -> WeightStats {
    Dispatch::new(VectorUnit::default()).run(Softmax {
        costs,
        temperature,
        weights,
    })
}

/// [`softmax_weights`] as a kernel, for a given vector unit.
struct Softmax<'a> {
    costs: &'a [Real],
    temperature: Real,
    weights: &'a mut [Real],
}

impl Kernel for Softmax<'_> {
    type Output = WeightStats;
    #[inline(always)]
    fn run(self) -> WeightStats {
        let (costs, weights) = (self.costs, self.weights);
        assert_eq!(
            costs.len(),
            weights.len(),
            "costs and weights differ in length"
        );
        let inv_temperature = 1.0 / self.temperature;
        let (full, rest) = costs.as_chunks::<LANES>();
        let (full_weights, rest_weights) = weights.as_chunks_mut::<LANES>();
        let mut shares: Vec<BlockShare> = full
            .iter()
            .zip(full_weights.iter_mut())
            .map(|(c, w)| {
                let (share, exps) = weigh_block(c, LANES, inv_temperature);
                *w = exps;
                share
            })
            .collect();
        // The last, partial block padded with +∞ (a cost that counts for nothing).
        let mut last = [Real::INFINITY; LANES];
        last[..rest.len()].copy_from_slice(rest);
        let (last_share, mut last_exps) = weigh_block(&last, rest.len(), inv_temperature);
        if !rest.is_empty() {
            shares.push(last_share);
        }
        let stats = combine(&mut shares, inv_temperature);
        for (block, share) in full_weights.iter_mut().zip(&shares) {
            share.normalise(block);
        }
        if let Some(share) = shares.get(full.len()) {
            share.normalise(&mut last_exps);
            rest_weights.copy_from_slice(&last_exps[..rest.len()]);
        }
        stats
    }
}

/// One block's share of the weighting ([`weigh_block`]), and after [`combine`] the
/// factor that turns its e_k into weights.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct BlockShare {
    /// The block's smallest finite cost m_b (+∞ if it has none).
    min_cost: Real,
    /// How many of its costs are finite.
    finite: u32,
    /// Z_b = Σ e_k, Σ e_k² and the sum of its finite costs.
    normaliser: f64,
    square_sum: f64,
    cost_sum: f64,
    /// c_b = s_b / Z, once combined: w_k = e_k · c_b (0 for a block without a finite cost).
    scale: Real,
}

impl BlockShare {
    /// How many of the block's costs are finite.
    #[inline(always)]
    pub(crate) fn finite(&self) -> u32 {
        self.finite
    }

    /// The block's weight factor c_b (valid after [`combine`]).
    #[inline(always)]
    pub(crate) fn scale(&self) -> Real {
        self.scale
    }

    /// Turns the block's e_k into its weights w_k = e_k · c_b, in place.
    #[inline(always)]
    pub(crate) fn normalise(&self, exps: &mut [Real]) {
        for e in exps {
            *e *= self.scale;
        }
    }
}

/// Weighs one block of costs against its own minimum: returns its share and its
/// e_k = exp(−(S_k − m_b)/λ) (0 for a non-finite cost and for the lanes from `valid` on,
/// the padding past the last sample). `inv_temperature` is 1/λ; where
/// it is ∞ (λ below 3·10⁻³⁹) the minimum's e_k is 1 by choice, not exp(0 · ∞), giving
/// the weights of λ → 0: the minimum's.
#[inline(always)]
pub(crate) fn weigh_block(
    costs: &[Real; LANES],
    valid: usize,
    inv_temperature: Real,
) -> (BlockShare, [Real; LANES]) {
    // In lane operations with float masks (with bools the compiler branches per lane).
    let costs = Lanes(*costs);
    let lane = Lanes::from_fn(|l| l as Real);
    let counted = lane.lt(valid as Real) & costs.abs().lt(Real::INFINITY);
    let finite_costs = Lanes::select(counted, costs, Real::INFINITY);
    let min_cost = pairwise(finite_costs.0, |a, b| if a < b { a } else { b });
    let x = exponent(finite_costs - min_cost, inv_temperature);
    let mut e = [0.0; LANES];
    for l in 0..LANES {
        e[l] = exp_nonpositive(x[l]);
    }
    let exps = Lanes::select(counted, Lanes(e), 0.0);
    let finite_costs = Lanes::select(counted, costs, 0.0);
    let e64: [f64; LANES] = std::array::from_fn(|l| f64::from(exps[l]));
    let share = BlockShare {
        min_cost,
        finite: pairwise_sum(Lanes::select(counted, 1.0, 0.0).0) as u32,
        normaliser: pairwise_sum(e64),
        square_sum: pairwise_sum(e64.map(|e| e * e)),
        cost_sum: pairwise_sum(finite_costs.0.map(f64::from)),
        scale: 0.0,
    };
    (share, exps.0)
}

/// −gap/λ for a gap ≥ 0 above a minimum, and exactly 0 at the minimum (or below it: a
/// NaN or −∞ gap, whose e_k the caller discards), so that 0 · ∞ never occurs: one gap
/// or a block's lanes.
#[inline(always)]
fn exponent<R: Num>(gap: R, inv_temperature: Real) -> R {
    R::select(gap.gt(0.0), -gap * inv_temperature, 0.0)
}

/// Combines the blocks' shares, in order: sets each block's weight factor c_b and
/// returns the weighting's summary (with every factor 0 when no cost is finite).
pub(crate) fn combine(blocks: &mut [BlockShare], inv_temperature: Real) -> WeightStats {
    let finite = blocks.iter().map(|b| b.finite as usize).sum::<usize>();
    let min_cost = blocks
        .iter()
        .map(|b| b.min_cost)
        .fold(Real::INFINITY, Real::min);
    if finite == 0 {
        blocks.iter_mut().for_each(|b| b.scale = 0.0);
        return WeightStats {
            finite,
            min_cost,
            mean_cost: Real::NAN,
            effective_sample_size: 0.0,
        };
    }
    // s_b, and Z = Σ s_b Z_b (≥ 1: the minimum's block has s_b = 1 and Z_b ≥ 1).
    let mut normaliser = 0.0;
    for b in blocks.iter_mut() {
        b.scale = if b.finite == 0 {
            0.0
        } else {
            exp_nonpositive(exponent(b.min_cost - min_cost, inv_temperature))
        };
        normaliser += f64::from(b.scale) * b.normaliser;
    }
    let inv = 1.0 / normaliser;
    let (mut square_sum, mut cost_sum) = (0.0, 0.0);
    for b in blocks.iter_mut() {
        let c = f64::from(b.scale) * inv;
        b.scale = c as Real;
        square_sum += c * c * b.square_sum;
        cost_sum += b.cost_sum;
    }
    WeightStats {
        finite,
        min_cost,
        mean_cost: (cost_sum / finite as f64) as Real,
        effective_sample_size: (1.0 / square_sum) as Real,
    }
}

/// Σ x in a fixed pairwise order (the upper half added to the lower half lane by lane,
/// down to one lane; N a power of two): the same bits on every vector unit, and log₂ N
/// dependent additions instead of N − 1.
#[inline(always)]
pub(crate) fn pairwise_sum<T: Copy + Add<Output = T>, const N: usize>(x: [T; N]) -> T {
    pairwise(x, |a, b| a + b)
}

/// x folded with `op` in the order of [`pairwise_sum`].
#[inline(always)]
fn pairwise<T: Copy, const N: usize>(mut x: [T; N], op: impl Fn(T, T) -> T) -> T {
    const { assert!(N.is_power_of_two()) };
    let mut n = N;
    while n > 1 {
        n /= 2;
        for i in 0..n {
            x[i] = op(x[i], x[i + n]);
        }
    }
    x[0]
}

/// eˣ for x ≤ 0 (NaN for NaN), branch-free: x = n ln 2 + r with |r| ≤ ln 2 / 2 (n by the
/// 1.5·2²³ rounding trick, ln 2 in two parts), eʳ by its Taylor polynomial of degree 7
/// in Estrin's order, and 2ⁿ from the exponent bits. The relative error is below 3·10⁻⁷
/// (a test measures it); below −86 it gives 0 (near −87.3 eˣ leaves f32's normal
/// numbers, and a subnormal result would cost a microcode assist per lane).
#[inline(always)]
pub fn exp_nonpositive(x: Real) -> Real {
    const ROUNDING: Real = 12_582_912.0;
    const LN2_HIGH: Real = 0.693_145_75;
    const LN2_LOW: Real = 1.428_606_8e-6;
    let clamped = x.max(-86.0);
    let shifted = clamped * std::f32::consts::LOG2_E + ROUNDING;
    let n = shifted - ROUNDING;
    let r = (clamped - n * LN2_HIGH) - n * LN2_LOW;
    let r2 = r * r;
    let r4 = r2 * r2;
    let low = (1.0 + r) + r2 * (0.5 + r * (1.0 / 6.0));
    let high = (1.0 / 24.0 + r * (1.0 / 120.0)) + r2 * (1.0 / 720.0 + r * (1.0 / 5040.0));
    let p = low + r4 * high;
    // n ∈ [−124, 0]: 2ⁿ is a normal float whose exponent field is n + 127. `shifted` is
    // 1.5·2²³ + n, whose bits are those of 1.5·2²³ plus n (an `as` cast would cost the
    // vectorisation: it saturates).
    let scale = Real::from_bits(shifted.to_bits().wrapping_sub(ROUNDING.to_bits() - 127) << 23);
    let e = p * scale;
    // 0 below −86 and x for NaN, in bit masks (with bools the compiler branches, which
    // keeps a loop of it over lanes from vectorising).
    let below = 0u32.wrapping_sub(u32::from(x < -86.0));
    let nan = 0u32.wrapping_sub(u32::from(x.is_nan()));
    Real::from_bits((e.to_bits() & !below & !nan) | (x.to_bits() & nan))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_weights() {
        let costs = [1.0, 2.0, Real::NAN, 1.0];
        let mut w = [0.0; 4];
        let s = softmax_weights(&costs, 1.0, &mut w);
        let e = (-1.0f64).exp();
        let z = 2.0 + e;
        assert!((w[0] as f64 - 1.0 / z).abs() < 1e-6);
        assert!((w[1] as f64 - e / z).abs() < 1e-6);
        assert_eq!(w[2], 0.0);
        assert_eq!(s.finite, 3);
        assert_eq!(s.min_cost, 1.0);
        assert!((s.mean_cost - 4.0 / 3.0).abs() < 1e-6);
        let ess = 1.0 / (2.0 / (z * z) + e * e / (z * z));
        assert!((s.effective_sample_size as f64 - ess).abs() < 1e-4);
    }

    #[test]
    fn huge_costs_stay_finite() {
        let costs = [1.0e9, 1.0e9 + 1.0];
        let mut w = [0.0; 2];
        softmax_weights(&costs, 1.0, &mut w);
        assert!(w.iter().all(|x| x.is_finite()));
        assert!((w[0] + w[1] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn a_tiny_temperature_gives_the_minimum_all_the_weight() {
        // 1/λ is ∞ in f32 for this λ: no 0 · ∞ may reach the weights.
        let costs = [3.0, 1.0, 2.0, 1.0];
        let mut w = [0.0; 4];
        let s = softmax_weights(&costs, 1.0e-40, &mut w);
        assert_eq!(w, [0.0, 0.5, 0.0, 0.5]);
        assert_eq!(s.effective_sample_size, 2.0);
    }

    #[test]
    fn a_tiny_temperature_shares_the_weight_among_minima_in_different_blocks() {
        let mut costs = [5.0; 17];
        (costs[3], costs[16]) = (1.0, 1.0);
        let mut w = [1.0; 17];
        let s = softmax_weights(&costs, 1.0e-40, &mut w);
        let mut expected = [0.0; 17];
        (expected[3], expected[16]) = (0.5, 0.5);
        assert_eq!(w, expected);
        assert_eq!(s.effective_sample_size, 2.0);
    }

    #[test]
    fn exp_gives_the_bits_of_its_earlier_form() {
        // The form before the bit masks: a saturating cast and branches.
        fn earlier(x: Real) -> Real {
            const ROUNDING: Real = 12_582_912.0;
            let clamped = x.max(-86.0);
            let n = (clamped * std::f32::consts::LOG2_E + ROUNDING) - ROUNDING;
            let r = (clamped - n * 0.693_145_75) - n * 1.428_606_8e-6;
            let (r2, r4) = (r * r, r * r * (r * r));
            let low = (1.0 + r) + r2 * (0.5 + r * (1.0 / 6.0));
            let high = (1.0 / 24.0 + r * (1.0 / 120.0)) + r2 * (1.0 / 720.0 + r * (1.0 / 5040.0));
            let e = (low + r4 * high) * Real::from_bits(((n as i32 + 127) as u32) << 23);
            if x < -86.0 {
                0.0
            } else if x.is_nan() {
                x
            } else {
                e
            }
        }
        // Every non-positive float (and the NaNs with the sign bit), in a stride, and +0.
        for bits in (0x8000_0000u32..=u32::MAX)
            .step_by(61)
            .chain([0, 0x8000_0000, u32::MAX])
        {
            let x = Real::from_bits(bits);
            assert_eq!(
                exp_nonpositive(x).to_bits(),
                earlier(x).to_bits(),
                "x = {x:e} ({bits:#x})"
            );
        }
    }

    #[test]
    fn no_finite_cost_gives_zero_weights() {
        let costs = [Real::INFINITY, Real::NAN];
        let mut w = [1.0; 2];
        let s = softmax_weights(&costs, 1.0, &mut w);
        assert_eq!(s.finite, 0);
        assert_eq!(w, [0.0, 0.0]);
    }

    #[test]
    fn exp_is_accurate_where_weights_live() {
        let mut worst: f64 = 0.0;
        for i in 0..=2_000_000 {
            let x = -86.0 * i as f64 / 2_000_000.0;
            let exact = (x as Real as f64).exp();
            let got = f64::from(exp_nonpositive(x as Real));
            worst = worst.max((got - exact).abs() / exact);
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-100.0), 0.0);
        assert_eq!(exp_nonpositive(Real::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive(Real::NAN).is_nan());
    }

    #[test]
    fn every_vector_unit_gives_the_same_weights() {
        let mut s = crate::noise::Stream::new(5);
        for k in [1, 15, 16, 17, 500, 1001] {
            let costs: Vec<Real> = (0..k)
                .map(|i| {
                    if i % 97 == 3 {
                        Real::NAN
                    } else {
                        s.uniform(0.0, 500.0) as Real
                    }
                })
                .collect();
            let mut reference = None;
            for unit in VectorUnit::ALL {
                let mut w = vec![0.0; k];
                let stats = Dispatch::new(unit).run(Softmax {
                    costs: &costs,
                    temperature: 3.0,
                    weights: &mut w,
                });
                let bits: Vec<u32> = w.iter().map(|x| x.to_bits()).collect();
                let got = (
                    bits,
                    stats.min_cost.to_bits(),
                    stats.mean_cost.to_bits(),
                    stats.effective_sample_size.to_bits(),
                );
                match &reference {
                    None => reference = Some(got),
                    Some(r) => assert_eq!(r, &got, "{unit} at K = {k}"),
                }
            }
        }
    }
}
