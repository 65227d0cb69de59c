//! The statistics of the evaluation: means with Student-t 95% confidence intervals,
//! Wilson intervals for success rates, paired comparisons, and the summary of a set of
//! episodes.

use serde::{Deserialize, Serialize};
use tmppi_envs::episode::{EpisodeOutcome, Termination};

/// A mean with its 95% confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanCi {
    /// How many values it rests on.
    pub n: usize,
    /// The sample mean (NaN when n = 0).
    pub mean: f64,
    /// Half-width of the 95% interval (NaN when n < 2).
    pub half_width: f64,
}

impl MeanCi {
    /// The mean of `values` and its Student-t 95% interval.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self {
                n,
                mean: f64::NAN,
                half_width: f64::NAN,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n < 2 {
            return Self {
                n,
                mean,
                half_width: f64::NAN,
            };
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        Self {
            n,
            mean,
            half_width: t_975(n - 1) * (var / n as f64).sqrt(),
        }
    }

    /// The interval's ends.
    pub fn interval(&self) -> (f64, f64) {
        (self.mean - self.half_width, self.mean + self.half_width)
    }
}

/// The 97.5% quantile of Student's t with `df` degrees of freedom (so ± it bounds a
/// two-sided 95% interval): exact table values up to 30, then the Cornish–Fisher
/// expansion around the normal quantile (error < 1e-4).
pub fn t_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281, 2.2010,
        2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860, 2.0796, 2.0739,
        2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        _ => {
            let z = 1.959_963_984_540_054f64;
            let v = df as f64;
            z + (z.powi(3) + z) / (4.0 * v)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * v * v)
        }
    }
}

/// A success rate with its Wilson 95% interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rate {
    /// Successes.
    pub successes: usize,
    /// Trials.
    pub n: usize,
    /// Lower end of the interval.
    pub low: f64,
    /// Upper end of the interval.
    pub high: f64,
}

impl Rate {
    /// `successes` of `n`.
    pub fn of(successes: usize, n: usize) -> Self {
        if n == 0 {
            return Self {
                successes,
                n,
                low: f64::NAN,
                high: f64::NAN,
            };
        }
        let z = 1.959_963_984_540_054f64;
        let (k, n_f) = (successes as f64, n as f64);
        let p = k / n_f;
        let denominator = 1.0 + z * z / n_f;
        let centre = (p + z * z / (2.0 * n_f)) / denominator;
        let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denominator;
        Self {
            successes,
            n,
            low: (centre - half).max(0.0),
            high: (centre + half).min(1.0),
        }
    }

    /// successes / n.
    pub fn value(&self) -> f64 {
        self.successes as f64 / self.n as f64
    }
}

/// The paired comparison of two methods over the same episodes: the mean of
/// `a_i − b_i` over the pairs where both are present (both succeeded).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    /// Mean of method a over the pairs.
    pub mean_a: f64,
    /// Mean of method b over the pairs.
    pub mean_b: f64,
    /// The mean difference a − b and its interval.
    pub difference: MeanCi,
}

impl Paired {
    /// Compares `a` and `b`, aligned by episode; `None` marks an episode left out
    /// (e.g. a failure) on that side.
    pub fn of(a: &[Option<f64>], b: &[Option<f64>]) -> Self {
        let pairs: Vec<(f64, f64)> = a
            .iter()
            .zip(b)
            .filter_map(|(x, y)| Some(((*x)?, (*y)?)))
            .collect();
        let n = pairs.len().max(1) as f64;
        let differences: Vec<f64> = pairs.iter().map(|(x, y)| x - y).collect();
        Self {
            mean_a: pairs.iter().map(|p| p.0).sum::<f64>() / n,
            mean_b: pairs.iter().map(|p| p.1).sum::<f64>() / n,
            difference: MeanCi::of(&differences),
        }
    }

    /// `better`, `worse` or `no significant difference` for a lower-is-better
    /// quantity of method a against b, from the 95% interval.
    pub fn verdict(&self) -> &'static str {
        let (lo, hi) = self.difference.interval();
        if self.difference.n < 2 || lo.is_nan() {
            "too few pairs to tell"
        } else if hi < 0.0 {
            "lower (better)"
        } else if lo > 0.0 {
            "higher (worse)"
        } else {
            "no significant difference"
        }
    }
}

/// A set of episodes in numbers: how they ended (with Wilson intervals), the cost and
/// steps of the successful ones and the planning time per step (with t intervals).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutcomeSummary {
    /// Episodes that reached the goal or completed the lap.
    pub successes: Rate,
    /// Episodes that ended in a collision.
    pub collisions: Rate,
    /// Episodes that ran out of steps.
    pub timeouts: Rate,
    /// Episode cost of the successful episodes.
    pub cost: MeanCi,
    /// Steps of the successful episodes.
    pub steps: MeanCi,
    /// Each episode's mean planning time per step (ms), over all episodes.
    pub planning_ms: MeanCi,
}

impl OutcomeSummary {
    /// Summarises `outcomes`.
    pub fn of<'a>(outcomes: impl IntoIterator<Item = &'a EpisodeOutcome>) -> Self {
        let outcomes: Vec<&EpisodeOutcome> = outcomes.into_iter().collect();
        let n = outcomes.len();
        let count = |p: Termination| outcomes.iter().filter(|o| o.termination == p).count();
        let successes: Vec<&&EpisodeOutcome> = outcomes.iter().filter(|o| o.success()).collect();
        Self {
            successes: Rate::of(successes.len(), n),
            collisions: Rate::of(count(Termination::Collision), n),
            timeouts: Rate::of(count(Termination::Timeout), n),
            cost: MeanCi::of(&successes.iter().map(|o| o.cost).collect::<Vec<_>>()),
            steps: MeanCi::of(&successes.iter().map(|o| o.steps as f64).collect::<Vec<_>>()),
            planning_ms: MeanCi::of(
                &outcomes
                    .iter()
                    .map(|o| o.mean_planning_ms())
                    .collect::<Vec<_>>(),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outcome_summary_by_hand() {
        let episode = |termination, steps, cost| EpisodeOutcome {
            termination,
            steps,
            cost,
            planning_ms: vec![0.5, 1.5],
        };
        let set = [
            episode(Termination::Success, 140, 1800.0),
            episode(Termination::Success, 150, 2000.0),
            episode(Termination::Collision, 20, 10_500.0),
            episode(Termination::Timeout, 150, 3000.0),
        ];
        let s = OutcomeSummary::of(&set);
        assert_eq!(s.successes, Rate::of(2, 4));
        assert_eq!(s.collisions, Rate::of(1, 4));
        assert_eq!(s.timeouts, Rate::of(1, 4));
        assert_eq!((s.cost.n, s.cost.mean), (2, 1900.0));
        assert_eq!(s.steps.mean, 145.0);
        assert_eq!((s.planning_ms.n, s.planning_ms.mean), (4, 1.0));
    }

    #[test]
    fn mean_and_interval_by_hand() {
        // 2, 4, 4, 4, 5, 5, 7, 9: mean 5, sample variance 32/7.
        let m = MeanCi::of(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert_eq!(m.n, 8);
        assert!((m.mean - 5.0).abs() < 1e-12);
        let expected = 2.3646 * (32.0f64 / 7.0 / 8.0).sqrt();
        assert!((m.half_width - expected).abs() < 1e-9, "{}", m.half_width);
        assert!(MeanCi::of(&[3.0]).half_width.is_nan());
        assert!(MeanCi::of(&[]).mean.is_nan());
    }

    #[test]
    fn t_quantiles() {
        assert_eq!(t_975(1), 12.7062);
        assert_eq!(t_975(10), 2.2281);
        // Published values: df 40 → 2.0211, 60 → 2.0003, 120 → 1.9799.
        for (df, t) in [(40, 2.0211), (60, 2.0003), (120, 1.9799)] {
            assert!((t_975(df) - t).abs() < 2e-4, "df {df}: {}", t_975(df));
        }
        // Continuous across the table's end (t(31) = 2.0395), and decreasing.
        assert!((t_975(31) - 2.0395).abs() < 2e-4, "{}", t_975(31));
        assert!(t_975(31) < t_975(30));
    }

    #[test]
    fn wilson_interval_by_hand() {
        // 8 of 10: centre (0.8 + 0.19208) / 1.38415 = 0.71674, half 0.22690.
        let r = Rate::of(8, 10);
        assert!((r.low - 0.4902).abs() < 1e-3, "{}", r.low);
        assert!((r.high - 0.9433).abs() < 1e-3, "{}", r.high);
        assert_eq!(r.value(), 0.8);
        let all = Rate::of(10, 10);
        assert!((all.high - 1.0).abs() < 1e-12);
        assert!(all.low > 0.69 && all.low < 0.73);
    }

    #[test]
    fn paired_comparison_by_hand() {
        let a = [Some(10.0), Some(12.0), None, Some(9.0), Some(11.0)];
        let b = [Some(11.0), Some(13.0), Some(5.0), Some(10.5), None];
        // Pairs: (10, 11), (12, 13), (9, 10.5): differences −1, −1, −1.5.
        let p = Paired::of(&a, &b);
        assert_eq!(p.difference.n, 3);
        assert!((p.mean_a - 31.0 / 3.0).abs() < 1e-12);
        assert!((p.mean_b - 34.5 / 3.0).abs() < 1e-12);
        assert!((p.difference.mean + 3.5 / 3.0).abs() < 1e-12);
        // Sample sd of (−1, −1, −1.5) = 0.288675; t(2) = 4.3027.
        let half = 4.3027 * 0.288_675_134_6 / 3f64.sqrt();
        assert!((p.difference.half_width - half).abs() < 1e-6);
        assert_eq!(p.verdict(), "lower (better)");
        let same = Paired::of(&[Some(1.0), Some(2.0)], &[Some(2.0), Some(1.0)]);
        assert_eq!(same.verdict(), "no significant difference");
    }
}
