//! The read-only queries over an [`Evaluation`]: the episodes of a setting, the
//! per-setting summaries, the paired comparisons, the cost–time front and the share of
//! MPPI's gap closed, every number a report shows, computed here once.

use serde::Serialize;

use super::{EpisodeResult, Evaluation};
use crate::method::Method;
use crate::stats::{MeanCi, Paired, Rate};

/// One method in one setting (K, moving obstacles), in numbers: computed here, once,
/// and only rendered by the command line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SettingSummary {
    /// Successes, with the Wilson interval.
    pub rate: Rate,
    /// Episodes that ended in a collision.
    pub collisions: usize,
    /// Cost of the successful episodes, with the t interval.
    pub cost: MeanCi,
    /// Steps of the successful episodes, with the t interval.
    pub steps: MeanCi,
    /// Mean inference time per step (ms).
    pub inference_ms: f64,
    /// Mean MPPI time per step, inference excluded (ms).
    pub mppi_ms: f64,
    /// Rejected learned proposals, summed over the episodes.
    pub rejected: usize,
    /// Share of the steps whose sampling was centred on the learned plan.
    pub learned_share: f64,
}

impl Evaluation {
    /// The episodes of `method` at K = `samples` with `moving` obstacles, by episode.
    pub fn select(&self, method: Method, samples: usize, moving: usize) -> Vec<&EpisodeResult> {
        let mut v: Vec<&EpisodeResult> = self
            .episodes
            .iter()
            .filter(|r| r.method == method && r.samples == samples && r.moving_obstacles == moving)
            .collect();
        v.sort_by_key(|r| r.episode);
        v
    }

    /// The methods of the sweeps: all but the compute-matched baselines, which run at
    /// the smallest K only.
    pub fn swept_methods(&self) -> Vec<Method> {
        self.methods
            .iter()
            .copied()
            .filter(|m| !m.is_matched())
            .collect()
    }

    /// The better of the two compute-matched baselines: more successes, then the lower
    /// mean cost over the maps both solve.
    pub fn better_matched(&self) -> Method {
        let k = self.settings.smallest_samples();
        let (a, b) = (Method::MppiMatched, Method::MppiShiftMatched);
        let (ra, rb) = (self.summary(a, k, 0).rate, self.summary(b, k, 0).rate);
        match ra.successes.cmp(&rb.successes) {
            std::cmp::Ordering::Greater => a,
            std::cmp::Ordering::Less => b,
            std::cmp::Ordering::Equal => {
                let p = self.paired(b, a, k, 0, |r| r.cost);
                if p.difference.n > 0 && p.difference.mean < 0.0 {
                    b
                } else {
                    a
                }
            }
        }
    }

    /// The verdict at equal wall-clock: the learned method of the compute match against
    /// the better compute-matched baseline, at the smallest K without moving obstacles
    /// (None when that baseline has no episodes). The rule, fixed before any result:
    /// it pays for itself when it has at least as many successes and its paired cost is
    /// lower, the 95% interval of the difference below zero over at least 2 pairs.
    pub fn verdict(&self) -> Option<Verdict> {
        let samples = self.settings.smallest_samples();
        let (method, baseline) = (self.compute_match.method, self.better_matched());
        if self.select(baseline, samples, 0).is_empty() {
            return None;
        }
        let (learned, against) = (
            self.summary(method, samples, 0).rate,
            self.summary(baseline, samples, 0).rate,
        );
        let cost = self.paired(method, baseline, samples, 0, |r| r.cost);
        let d = cost.difference;
        Some(Verdict {
            method,
            baseline,
            samples,
            learned,
            baseline_rate: against,
            cost,
            pays_for_itself: learned.successes >= against.successes
                && d.n >= 2
                && d.mean + d.half_width < 0.0,
        })
    }

    /// The time per step of `method` at K = `samples`, if it was timed (a matched
    /// baseline's is its matched K's).
    pub fn step_ms(&self, method: Method, samples: usize) -> Option<f64> {
        match method {
            Method::MppiMatched => Some(self.compute_match.mppi.ms),
            Method::MppiShiftMatched => Some(self.compute_match.shift.ms),
            _ => self
                .step_times
                .iter()
                .find(|t| t.method == method && t.samples == samples)
                .map(|t| t.ms),
        }
    }

    /// The methods with episodes in a setting, in table order.
    pub fn methods_in(&self, samples: usize, moving: usize) -> Vec<Method> {
        self.methods
            .iter()
            .copied()
            .filter(|&m| !self.select(m, samples, moving).is_empty())
            .collect()
    }

    /// The summary of `method` in one setting.
    pub fn summary(&self, method: Method, samples: usize, moving: usize) -> SettingSummary {
        let runs = self.select(method, samples, moving);
        let ok: Vec<&&EpisodeResult> = runs.iter().filter(|r| r.success).collect();
        let n = runs.len().max(1) as f64;
        let steps: usize = runs.iter().map(|r| r.steps).sum();
        SettingSummary {
            rate: Rate::of(ok.len(), runs.len()),
            collisions: runs.iter().filter(|r| r.collision).count(),
            cost: MeanCi::of(&ok.iter().map(|r| r.cost).collect::<Vec<_>>()),
            steps: MeanCi::of(&ok.iter().map(|r| r.steps as f64).collect::<Vec<_>>()),
            inference_ms: runs.iter().map(|r| r.inference_ms).sum::<f64>() / n,
            mppi_ms: runs.iter().map(|r| r.mppi_ms).sum::<f64>() / n,
            rejected: runs.iter().map(|r| r.rejected_proposals).sum(),
            learned_share: runs.iter().map(|r| r.seeded_learned).sum::<usize>() as f64
                / steps.max(1) as f64,
        }
    }

    /// The paired comparison `method` − `baseline` of `value` in one setting, over the
    /// episodes where both succeeded.
    pub fn paired(
        &self,
        method: Method,
        baseline: Method,
        samples: usize,
        moving: usize,
        value: fn(&EpisodeResult) -> f64,
    ) -> Paired {
        let side = |m| -> Vec<Option<f64>> {
            self.select(m, samples, moving)
                .iter()
                .map(|r| r.success.then(|| value(r)))
                .collect()
        };
        Paired::of(&side(method), &side(baseline))
    }
}

/// The verdict at equal wall-clock ([`Evaluation::verdict`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Verdict {
    /// The learned method (the compute match's).
    pub method: Method,
    /// The better compute-matched baseline.
    pub baseline: Method,
    /// The K of the learned method.
    pub samples: usize,
    /// The learned method's successes.
    pub learned: Rate,
    /// The baseline's successes.
    pub baseline_rate: Rate,
    /// The paired cost, learned − baseline, over the maps both succeed on.
    pub cost: Paired,
    /// Whether it pays for itself: better at the same time per step.
    pub pays_for_itself: bool,
}

/// A point of the cost–time front: a method at one K without moving obstacles, its
/// time per step and its results.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrontPoint {
    /// The method.
    pub method: Method,
    /// K (a matched baseline's own K).
    pub samples: usize,
    /// Its time per step (ms; one thread, undisturbed, the whole decision; the median
    /// of its timing rounds).
    pub ms: f64,
    /// The fastest and the slowest of those rounds (ms).
    pub spread_ms: [f64; 2],
    /// Its results over the held-out maps.
    pub summary: SettingSummary,
}

impl Evaluation {
    /// Every method at every K it ran without moving obstacles, with its time per
    /// step, by method then K; the compute-matched baselines at their own K.
    pub fn front(&self) -> Vec<FrontPoint> {
        let smallest = self.settings.smallest_samples();
        let mut points: Vec<FrontPoint> = self
            .step_times
            .iter()
            .map(|t| FrontPoint {
                method: t.method,
                samples: t.samples,
                ms: t.ms,
                spread_ms: t.spread_ms,
                summary: self.summary(t.method, t.samples, 0),
            })
            .collect();
        for (method, m) in [
            (Method::MppiMatched, self.compute_match.mppi),
            (Method::MppiShiftMatched, self.compute_match.shift),
        ] {
            if !self.select(method, smallest, 0).is_empty() {
                points.push(FrontPoint {
                    method,
                    samples: m.samples,
                    ms: m.ms,
                    spread_ms: m.spread_ms,
                    summary: self.summary(method, smallest, 0),
                });
            }
        }
        points.sort_by_key(|p| (p.method, p.samples));
        points
    }

    /// The best point of the front within `budget_ms` per step: the most successes,
    /// then the lowest mean cost over the successful episodes (None if nothing fits).
    pub fn best_within(&self, budget_ms: f64) -> Option<FrontPoint> {
        self.front()
            .into_iter()
            .filter(|p| p.ms <= budget_ms && !p.method.is_matched())
            .min_by(|a, b| {
                b.summary
                    .rate
                    .successes
                    .cmp(&a.summary.rate.successes)
                    .then(a.summary.cost.mean.total_cmp(&b.summary.cost.mean))
            })
    }
}

/// How much of MPPI's own cost gap between two sample counts a method closes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GapClosed {
    /// Maps where the method at the small K and MPPI at both K succeeded.
    pub maps: usize,
    /// MPPI's mean cost on them at the small K.
    pub mppi_small: f64,
    /// MPPI's mean cost on them at the large K.
    pub mppi_large: f64,
    /// The method's mean cost on them at the small K.
    pub method: f64,
    /// (mppi_small − method) / (mppi_small − mppi_large): 1 is as good as MPPI at the
    /// large K.
    pub share: f64,
}

impl Evaluation {
    /// The share of MPPI's cost gap between K = `small` and K = `large` (no moving
    /// obstacles) that `method` at K = `small` closes, over the maps all three solve
    /// (None without such maps or without a gap).
    pub fn gap_closed(&self, method: Method, small: usize, large: usize) -> Option<GapClosed> {
        let cost = |m, k| -> Vec<Option<f64>> {
            let mut by_map = vec![None; self.settings.episodes];
            for r in self.select(m, k, 0) {
                if r.success && r.episode < by_map.len() {
                    by_map[r.episode] = Some(r.cost);
                }
            }
            by_map
        };
        let (a, b, c) = (
            cost(Method::Mppi, small),
            cost(Method::Mppi, large),
            cost(method, small),
        );
        let both: Vec<(f64, f64, f64)> = (0..a.len())
            .filter_map(|i| Some((a[i]?, b[i]?, c[i]?)))
            .collect();
        let n = both.len() as f64;
        let mean = |f: fn(&(f64, f64, f64)) -> f64| both.iter().map(f).sum::<f64>() / n;
        let (small_cost, large_cost, method_cost) = (mean(|x| x.0), mean(|x| x.1), mean(|x| x.2));
        (!both.is_empty() && small_cost > large_cost).then(|| GapClosed {
            maps: both.len(),
            mppi_small: small_cost,
            mppi_large: large_cost,
            method: method_cost,
            share: (small_cost - method_cost) / (small_cost - large_cost),
        })
    }
}
