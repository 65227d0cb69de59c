//! What a planning step returns: the plan and its diagnostics, and why a step failed.

use std::time::Duration;

use crate::Real;
#[cfg(doc)]
use crate::{Mppi, WarmStart};

/// A controller in closed loop: reset with a seed, then a command per state, with the
/// last step's solution. [`Mppi`] implements it, whatever its warm start (so
/// TransformerMPPI, an `Mppi` with a learned warm start, does too).
pub trait Controller {
    /// Starts a new episode: forgets the plan and reseeds the sampling.
    fn reset(&mut self, seed: u64);

    /// Plans from `state` and returns the control to apply now.
    ///
    /// Fails only on bad input (a state of the wrong length or with a non-finite entry);
    /// what happened while planning is reported in [`Controller::solution`].
    fn command(&mut self, state: &[Real]) -> Result<&[Real], StateError>;

    /// The outcome of the last planning step.
    fn solution(&self) -> &Solution;
}

/// A state the controller cannot plan from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateError {
    /// The state has the wrong length.
    #[error("state has {found} entries but the dynamics have {expected}")]
    Dimension {
        /// The dynamics' state dimension.
        expected: usize,
        /// The given length.
        found: usize,
    },
    /// The state contains NaN or ±∞.
    #[error("state[{index}] is {value}: cannot plan from a non-finite state")]
    NonFinite {
        /// Index of the first non-finite entry.
        index: usize,
        /// Its value.
        value: Real,
    },
}

/// Why a planning step failed: a bad state, or an error of the problem that evaluated
/// the samples ([`crate::BatchProblem`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError<E> {
    /// The state cannot be planned from.
    #[error(transparent)]
    State(StateError),
    /// The problem failed (a callback's error).
    #[error("the problem failed: {0}")]
    Problem(E),
}

/// What happened in the last planning step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// No planning step since the last reset.
    NotPlanned,
    /// A new plan was computed.
    Planned,
    /// The warm start proposed a non-finite mean; the step planned around the previous
    /// plan instead.
    WarmStartRejected,
    /// No sample had a finite cost; the previous plan is kept unchanged.
    NoFiniteCost,
}

/// The plan and diagnostics of the last planning step.
#[derive(Debug, Clone)]
pub struct Solution {
    /// U*: the plan, H × m row-major.
    pub plan: Vec<Real>,
    /// m: controls per step.
    pub control_dim: usize,
    /// What happened.
    pub status: Status,
    /// Smallest finite sample cost of the last iteration.
    pub min_cost: Real,
    /// Mean finite sample cost of the last iteration.
    pub mean_cost: Real,
    /// Effective sample size 1 / Σ w² of the last iteration.
    pub effective_sample_size: Real,
    /// Share of the last iteration's samples whose rollout collided.
    pub collision_share: Real,
    /// Number of samples with a finite cost in the last iteration.
    pub finite_samples: usize,
    /// The plan the step sampled around: 0 the warm start's mean, i ≥ 1 its i-th
    /// candidate ([`WarmStart::candidates`]), the cheapest without noise.
    pub chosen_candidate: usize,
    /// Candidates of the step that were not finite (never sampled, never chosen).
    pub rejected_candidates: usize,
    /// Wall-clock time of the whole planning step.
    pub planning_time: Duration,
    /// Where that time went.
    pub phases: PhaseTimes,
    /// The step's parallel sections shared out on the planner's own pool (`threads:
    /// Some(t)`, t ≥ 2): one per iteration, the rollouts with their blocks' weights and
    /// weighted sums (of the native planner; a [`crate::BatchProblem`]'s run on the
    /// caller), where it has more than one part (more samples than `chunk_size`). 0 on
    /// one thread and on rayon. Like the other fields, kept from the last step when a
    /// step is refused before planning.
    pub pool_sections: u32,
    /// How many of [`Self::pool_sections`] a helper thread took part in. Well below
    /// them, the helpers were asleep when the sections came (steps further apart than
    /// their millisecond of spinning) or had no CPU to themselves.
    pub helped_sections: u32,
}

/// The parts of a planning step's wall-clock time, summed over its iterations. What
/// they leave of [`Solution::planning_time`] is the warm start's proposal, the
/// candidates' scoring and the bookkeeping.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PhaseTimes {
    /// Drawing the samples, rolling them out and scoring them (fused, block by block;
    /// [`Mppi::time_noise`] times the drawing alone), then weighing each block and
    /// summing its samples against its own minimum cost ([`crate::weights`]).
    pub roll_out: Duration,
    /// The blocks' weights combined and the weights exp(−(S − min S) / λ) normalised.
    pub weights: Duration,
    /// The blocks' weighted sums combined into the plan, the smoothing and the clamp.
    pub sum: Duration,
}

impl Solution {
    pub(super) fn new(horizon: usize, control_dim: usize) -> Self {
        Self {
            plan: vec![0.0; horizon * control_dim],
            control_dim,
            status: Status::NotPlanned,
            min_cost: Real::NAN,
            mean_cost: Real::NAN,
            effective_sample_size: 0.0,
            collision_share: 0.0,
            finite_samples: 0,
            chosen_candidate: 0,
            rejected_candidates: 0,
            planning_time: Duration::ZERO,
            phases: PhaseTimes::default(),
            pool_sections: 0,
            helped_sections: 0,
        }
    }

    /// H: steps in the plan.
    pub fn horizon(&self) -> usize {
        self.plan.len() / self.control_dim
    }

    /// The control of the plan at step `t`.
    pub fn control(&self, t: usize) -> &[Real] {
        &self.plan[t * self.control_dim..(t + 1) * self.control_dim]
    }
}
