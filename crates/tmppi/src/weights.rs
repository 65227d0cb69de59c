//! The MPPI weights w_k = exp(−(S_k − min S)/λ) / Σ_j exp(−(S_j − min S)/λ).

use crate::Real;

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
/// # Panics
/// If `costs` and `weights` differ in length.
pub fn softmax_weights(costs: &[Real], temperature: Real, weights: &mut [Real]) -> WeightStats {
    assert_eq!(
        costs.len(),
        weights.len(),
        "costs and weights differ in length"
    );
    let mut finite = 0usize;
    let mut min_cost = Real::INFINITY;
    let mut sum = 0.0f64;
    for &c in costs {
        if c.is_finite() {
            finite += 1;
            min_cost = min_cost.min(c);
            sum += c as f64;
        }
    }
    if finite == 0 {
        weights.fill(0.0);
        return WeightStats {
            finite,
            min_cost,
            mean_cost: Real::NAN,
            effective_sample_size: 0.0,
        };
    }
    let inv_temperature = 1.0 / temperature as f64;
    let mut normaliser = 0.0f64;
    for (w, &c) in weights.iter_mut().zip(costs) {
        let e = if c.is_finite() {
            (-((c - min_cost) as f64) * inv_temperature).exp()
        } else {
            0.0
        };
        *w = e as Real;
        normaliser += e;
    }
    // normaliser ≥ 1: the minimum contributes exp(0).
    let inv = 1.0 / normaliser;
    let mut sum_sq = 0.0f64;
    for w in weights.iter_mut() {
        let v = *w as f64 * inv;
        *w = v as Real;
        sum_sq += v * v;
    }
    WeightStats {
        finite,
        min_cost,
        mean_cost: (sum / finite as f64) as Real,
        effective_sample_size: (1.0 / sum_sq) as Real,
    }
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
    fn no_finite_cost_gives_zero_weights() {
        let costs = [Real::INFINITY, Real::NAN];
        let mut w = [1.0; 2];
        let s = softmax_weights(&costs, 1.0, &mut w);
        assert_eq!(s.finite, 0);
        assert_eq!(w, [0.0, 0.0]);
    }
}
