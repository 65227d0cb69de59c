//! The time per step of each method at each K, and the compute-matched K, measured in
//! interleaved rounds so that the verdict at equal wall-clock holds on a machine whose
//! speed drifts (a frequency change, a busy neighbour).
//!
//! A timing is the mean decision time over up to [`TIMING_STEPS`] steps of the first
//! map without moving obstacles, the first (cold) decision left out, on one thread.
//! Every (method, K) of the cost–time front takes its turn once a round, for
//! [`TIMING_ROUNDS`] rounds (each round starting one further along, so that no pair
//! always follows the same one), and its time is the median of its rounds; the
//! report gives their range as the spread.
//!
//! The compute-matched K of a baseline is then searched against the best learned
//! method's time at the smallest K: each K the search tries is timed in rounds that
//! alternate with the learned method's, and every learned timing joins its rounds,
//! so both sides of each comparison are measured in the same minutes. Once the search
//! is done, a baseline's matched K is the largest K tried whose median fits the learned
//! method's final median; when not even the smallest K fits, the match says so
//! ([`MatchedK::fits`]) instead of flooring the K.

use std::collections::BTreeMap;

use tmppi::MppiConfig;
use tmppi_envs::episode::Env;

use super::{
    ComputeMatch, EnvFactory, EvalSettings, Job, MatchedK, Models, StepTime, job_policy,
    time_decisions,
};
use crate::LearnError;
use crate::method::Method;

/// Rounds each time per step is the median of.
pub const TIMING_ROUNDS: usize = 5;

/// The most steps a timing runs.
pub const TIMING_STEPS: usize = 60;

/// The name of the thread the timings of the cost–time front run on, while they run.
pub const TIMING_THREAD: &str = "tmppi-timing";

/// The most samples the compute-matched MPPI is given.
const MAX_MATCHED_SAMPLES: usize = 1 << 17;

/// Each (method, K) timed, with the mean decision time of each of its rounds (ms).
type Rounds = BTreeMap<(Method, usize), Vec<f64>>;

/// The median of `values` (the mean of the middle two for an even count; NaN if empty).
pub fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
}

/// The time of every (method, K) of `front` ([`StepTime`], median and range of its
/// rounds) and the compute-matched K, on a one-thread pool of their own.
pub(super) fn time_steps<E: Env>(
    settings: &EvalSettings,
    front: &[(Method, usize)],
    make_env: &impl EnvFactory<E>,
    mppi: &MppiConfig,
    models: &Models<'_>,
) -> Result<(Vec<StepTime>, ComputeMatch), LearnError> {
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        // Named, so that `top -H` (and the Python tests' Ctrl-C) can tell the phase.
        .thread_name(|_| TIMING_THREAD.into())
        .build()
        .map_err(|e| LearnError::InvalidConfig {
            field: "threads".into(),
            reason: format!("cannot build a one-thread pool to time the steps: {e}"),
        })?;
    one_thread.install(|| {
        let timer = Timer {
            settings,
            make_env,
            mppi,
            models,
        };
        let mut rounds: Rounds = front.iter().map(|&key| (key, Vec::new())).collect();
        for round in 0..TIMING_ROUNDS {
            for i in 0..front.len() {
                timer.round(front[(i + round) % front.len()], &mut rounds)?;
            }
        }
        let matched = timer.compute_match(&mut rounds)?;
        let times = front
            .iter()
            .map(|&(method, samples)| step_time(method, samples, &rounds[&(method, samples)]))
            .collect();
        Ok((times, matched))
    })
}

/// The [`StepTime`] of `method` at `samples` from its rounds.
fn step_time(method: Method, samples: usize, rounds: &[f64]) -> StepTime {
    let spread = rounds
        .iter()
        .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], &v| {
            [lo.min(v), hi.max(v)]
        });
    StepTime {
        method,
        samples,
        ms: median(rounds),
        spread_ms: spread,
        rounds: rounds.len(),
    }
}

/// The match of `baseline` against `budget` (ms): the largest K it was timed at whose
/// median fits, or its smallest K `smallest`, marked as not fitting, when none does.
fn matched(rounds: &Rounds, baseline: Method, smallest: usize, budget: f64) -> MatchedK {
    let timed = |samples: usize| {
        let times = rounds
            .get(&(baseline, samples))
            .map_or(&[][..], Vec::as_slice);
        step_time(baseline, samples, times)
    };
    let tried = rounds
        .keys()
        .filter(|(m, _)| *m == baseline)
        .map(|&(_, k)| k);
    let (samples, fits) = match tried.filter(|&k| timed(k).ms <= budget).max() {
        Some(samples) => (samples, true),
        None => (smallest, false),
    };
    let t = timed(samples);
    MatchedK {
        samples,
        ms: t.ms,
        spread_ms: t.spread_ms,
        fits,
    }
}

/// What one timing needs.
struct Timer<'a, F> {
    settings: &'a EvalSettings,
    make_env: &'a F,
    mppi: &'a MppiConfig,
    models: &'a Models<'a>,
}

impl<F> Timer<'_, F> {
    /// One round of `key`: a timing of `method` at K = `samples` (ms per decision), from a
    /// fresh env and policy, added to its rounds.
    fn round<E: Env>(
        &self,
        key @ (method, samples): (Method, usize),
        rounds: &mut Rounds,
    ) -> Result<(), LearnError>
    where
        F: EnvFactory<E>,
    {
        let job = Job {
            samples,
            moving: 0,
            episode: 0,
            method,
            planner_samples: samples,
            seed: self.settings.first_seed,
        };
        let (mut env, policy) = job_policy(job, self.make_env, self.mppi, self.models)?;
        let ms = time_decisions(job.seed, &mut env, policy)?;
        rounds.entry(key).or_default().push(ms);
        Ok(())
    }

    /// The compute-matched K of MPPI and of MPPI+shift against the best learned
    /// method at the smallest K: each baseline's K grows by a quarter until two rungs
    /// in a row are slower (one slower rung is taken for noise), then a bisection
    /// between the last rung that fits and the next, each K tried timed in rounds
    /// alternating with the learned method's ([`Self::fits`]).
    fn compute_match<E: Env>(&self, rounds: &mut Rounds) -> Result<ComputeMatch, LearnError>
    where
        F: EnvFactory<E>,
    {
        let smallest = self.settings.smallest_samples();
        let learned = (self.models.best(), smallest);
        if rounds.get(&learned).is_none_or(Vec::is_empty) {
            for _ in 0..TIMING_ROUNDS {
                self.round(learned, rounds)?;
            }
        }
        for baseline in [Method::Mppi, Method::MppiShift] {
            self.search(baseline, learned, rounds)?;
        }
        // The matches against the learned method's final median, from everything timed.
        let budget = median(&rounds[&learned]);
        Ok(ComputeMatch {
            method: learned.0,
            method_ms: budget,
            method_spread_ms: step_time(learned.0, smallest, &rounds[&learned]).spread_ms,
            mppi: matched(rounds, Method::Mppi, smallest, budget),
            shift: matched(rounds, Method::MppiShift, smallest, budget),
        })
    }

    /// The rungs and the bisection of [`Self::compute_match`] for `baseline`.
    fn search<E: Env>(
        &self,
        baseline: Method,
        learned: (Method, usize),
        rounds: &mut Rounds,
    ) -> Result<(), LearnError>
    where
        F: EnvFactory<E>,
    {
        let smallest = learned.1;
        let mut fit = smallest;
        self.fits(baseline, smallest, learned, rounds)?;
        let (mut next, mut slower, mut too_many) = (smallest, 0, None);
        while next < MAX_MATCHED_SAMPLES && slower < 2 {
            next += next.div_ceil(4);
            if self.fits(baseline, next, learned, rounds)? {
                (fit, slower, too_many) = (next, 0, None);
            } else {
                slower += 1;
                too_many.get_or_insert(next);
            }
        }
        if let Some(mut high) = too_many {
            for _ in 0..6 {
                let mid = fit + (high - fit) / 2;
                if mid == fit {
                    break;
                }
                if self.fits(baseline, mid, learned, rounds)? {
                    fit = mid;
                } else {
                    high = mid;
                }
            }
        }
        Ok(())
    }

    /// Whether `baseline` at K = `samples` fits the learned method's time: both medians
    /// of their rounds, a K not timed yet timed in rounds alternating with the learned
    /// method's (which join its rounds).
    fn fits<E: Env>(
        &self,
        baseline: Method,
        samples: usize,
        learned: (Method, usize),
        rounds: &mut Rounds,
    ) -> Result<bool, LearnError>
    where
        F: EnvFactory<E>,
    {
        let key = (baseline, samples);
        if rounds.get(&key).is_none_or(Vec::is_empty) {
            for _ in 0..TIMING_ROUNDS {
                self.round(learned, rounds)?;
                self.round(key, rounds)?;
            }
        }
        Ok(median(&rounds[&key]) <= median(&rounds[&learned]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_of_odd_even_and_empty_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&[]).is_nan());
        // One outlier moves a median no further than to the next value.
        assert_eq!(median(&[1.0, 1.1, 50.0, 0.9, 1.2]), 1.1);
    }

    #[test]
    fn a_match_is_the_largest_k_whose_median_fits_or_says_none_does() {
        let mut rounds = Rounds::new();
        for (k, ms) in [
            (50, [1.0, 1.2, 0.9]),
            (63, [1.3, 1.4, 9.0]),
            (79, [2.0, 1.6, 1.7]),
        ] {
            rounds.insert((Method::Mppi, k), ms.to_vec());
        }
        // A slow round of K = 63 does not move its median (1.4) past the budget.
        let m = matched(&rounds, Method::Mppi, 50, 1.5);
        assert_eq!(
            (m.samples, m.ms, m.spread_ms, m.fits),
            (63, 1.4, [1.3, 9.0], true)
        );
        // Not even the smallest K fits: said, not floored to a K that would.
        let m = matched(&rounds, Method::Mppi, 50, 0.5);
        assert_eq!((m.samples, m.ms, m.fits), (50, 1.0, false));
        // Another method's timings are not the baseline's.
        let m = matched(&rounds, Method::MppiShift, 50, 1.5);
        assert!(!m.fits && m.samples == 50 && m.ms.is_nan());
    }
}
