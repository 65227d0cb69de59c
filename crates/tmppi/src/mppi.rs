//! The MPPI controller.

use std::time::{Duration, Instant};

use crate::noise::{fill_normal_lanes, stream_key};
use crate::num::{Mask, Num, each};
use crate::simd::{Dispatch, Kernel};
use crate::smoothing::SavitzkyGolay;
use crate::threads::{Parts, Threads};
use crate::weights::{BlockShare, combine, pairwise_sum, weigh_block};
use crate::{
    ConfigError, ControlBounds, Cost, Dynamics, Flags, LANES, Lanes, MppiConfig, Real, WarmStart,
};

/// Lanes of a block's weighted sum Σ e_k V_k per entry: lane l holds samples l and
/// l + 8 of the block, (e V)_l + (e V)_{l+8} (one vertical addition of vector halves).
/// The sum over the blocks keeps the lanes apart until the end: a sum across the lanes
/// of a vector takes a shuffle per step, and per block and entry it cost more than the
/// rest of the weighted sum.
const FOLDED: usize = LANES / 2;

/// One entry of a block's weighted sum, in [`FOLDED`] lanes.
type Folded = [Real; FOLDED];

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
    fn new(horizon: usize, control_dim: usize) -> Self {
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

/// Model predictive path integral control.
///
/// Every buffer is allocated in [`Mppi::new`]; a planning step allocates nothing. The
/// samples live in blocks of [`LANES`] in structure-of-arrays layout; each block is drawn,
/// clamped, rolled out ([`Dynamics::step_lanes`]) and scored ([`Cost::stage_lanes`]) in
/// one pass. Blocks run in parallel ([`MppiConfig::threads`]: the calling thread, the
/// planner's own pool or the rayon pool it is called on) in work items of at most
/// `chunk_size` samples (rounded up to whole blocks), and every reduction runs in a fixed
/// order, so a seed gives bit-identical plans for any number of threads.
///
/// ```
/// use tmppi::{ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, Num, Stage, Status};
///
/// struct Line; // x' = x + 0.1·u, |u| ≤ 1
/// impl Dynamics for Line {
///     fn state_dim(&self) -> usize { 1 }
///     fn control_dim(&self) -> usize { 1 }
///     fn control_bounds(&self) -> ControlBounds { ControlBounds::new(&[(-1.0, 1.0)]) }
///     fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) { next[0] = x[0] + u[0] * 0.1; }
/// }
/// struct Target; // reach x = 1
/// impl Cost for Target {
///     fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> { Stage::new((x[0] - 1.0).square()) }
/// }
///
/// let config = MppiConfig { samples: 200, horizon: 10, noise_sigma: vec![0.5], threads: Some(1), ..Default::default() };
/// let mut mppi = Mppi::new(config.clone(), Line, Target)?;
/// mppi.reset(42);
/// let mut x = 0.0;
/// for _ in 0..30 {
///     let u = mppi.command(&[x])?[0];
///     x += u * 0.1;
/// }
/// assert!((x - 1.0).abs() < 0.1, "x = {x}");
/// assert_eq!(mppi.solution().status, Status::Planned);
/// // The same seed gives the same plan, whatever the thread count.
/// let mut one = Mppi::new(config.clone(), Line, Target)?;
/// let mut two = Mppi::new(MppiConfig { threads: Some(2), ..config }, Line, Target)?;
/// one.reset(7);
/// two.reset(7);
/// assert_eq!(one.command(&[0.3])?, two.command(&[0.3])?);
/// // A state with NaN is an error, never a NaN plan.
/// assert!(one.command(&[f32::NAN]).is_err());
/// # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
/// ```
pub struct Mppi<D, C, W = Box<dyn WarmStart>> {
    config: MppiConfig,
    dynamics: D,
    cost: C,
    bounds: ControlBounds,
    warm_start: W,
    smoother: Option<SavitzkyGolay>,
    state_dim: usize,
    control_dim: usize,
    mean_samples: usize,
    /// 1/σ² per control dimension, for the control-cost term.
    inverse_variance: Vec<Real>,
    seed: u64,
    step: u64,
    /// x0 of the current step.
    state: Vec<Real>,
    /// U of the current iteration, H × m.
    mean: Vec<Real>,
    /// The warm start's mean and candidates, clamped, H × m each (empty for a warm start
    /// without candidates), and how many of them the current step scores.
    pinned: Vec<Real>,
    pinned_count: usize,
    /// The clamped samples V in blocks of `LANES`: block b holds H × m lane vectors, entry
    /// (b, t·m + i, l) being control i at step t of sample b·LANES + l.
    samples: Vec<Lanes>,
    /// Sample costs, collision flags and weights, padded to whole blocks (the padding
    /// lanes are rolled out but never weighted). Between the rollouts and the average,
    /// `weights` holds each block's e_k ([`crate::weights`]).
    costs: Vec<Real>,
    collided: Vec<bool>,
    weights: Vec<Real>,
    /// Each block's share of the weighting, and its weighted sum Σ e_k V_k (H × m
    /// entries, folded).
    shares: Vec<BlockShare>,
    block_sums: Vec<Folded>,
    /// The plan's sum over the blocks, per folded lane (H × m).
    plan_sums: Vec<Folded>,
    /// Per block of samples: two lane states (n lane vectors each) for the rollout, and
    /// with `record_rollouts` the H states it reached (H × n lane vectors).
    rollout_states: Vec<Lanes>,
    /// Lane vectors of `rollout_states` per block.
    scratch_per_block: usize,
    /// The last applied controls (oldest first) for smoothing, and how many are valid.
    applied: Vec<Real>,
    applied_count: usize,
    smoothing_input: Vec<Real>,
    smoothing_output: Vec<Real>,
    solution: Solution,
    /// The plan before the current step, restored if the step fails.
    backup: Vec<Real>,
    /// Where the parallel sections run ([`MppiConfig::threads`]); an own pool is
    /// started once, here.
    threads: Threads,
    /// The vector unit of the rollouts and the reduction ([`MppiConfig::vector_unit`]).
    simd: Dispatch,
}

impl<D: Dynamics, C: Cost> Mppi<D, C> {
    /// Builds the controller with the config's built-in warm start, validating `config`
    /// against `dynamics` and allocating every buffer of the planning step. The sampling
    /// seed is 0 until [`Controller::reset`].
    pub fn new(config: MppiConfig, dynamics: D, cost: C) -> Result<Self, ConfigError> {
        let n = dynamics.state_dim();
        let m = dynamics.control_dim();
        config.validate(m)?;
        let bounds = dynamics.control_bounds();
        if bounds.lower.len() != m || bounds.upper.len() != m {
            return Err(ConfigError::DimensionMismatch {
                field: "control_bounds".into(),
                expected: m,
                found: bounds.lower.len().min(bounds.upper.len()),
            });
        }
        for i in 0..m {
            let (lo, hi) = (bounds.lower[i], bounds.upper[i]);
            if lo.is_nan() || hi.is_nan() || lo > hi {
                return Err(ConfigError::Invalid {
                    field: format!("control_bounds[{i}]"),
                    reason: format!("lower {lo} must not exceed upper {hi}"),
                });
            }
        }
        for (field, dim) in [("state_dim", n), ("control_dim", m)] {
            if dim == 0 {
                return Err(ConfigError::Invalid {
                    field: field.into(),
                    reason: "must be at least 1".into(),
                });
            }
        }
        let (k, h) = (config.samples, config.horizon);
        check_memory(&config, m, n)?;
        let hm = h * m;
        let lane_blocks = k.div_ceil(LANES);
        let scratch_per_block = scratch_per_block(&config, n);
        let padded = lane_blocks * LANES;
        let half_window = config.smoothing.window / 2;
        let smoother = config
            .smoothing
            .enabled
            .then(|| SavitzkyGolay::new(config.smoothing.window, config.smoothing.order));
        Ok(Self {
            warm_start: config.warm_start.build(&config.u_init),
            mean_samples: config.mean_samples(),
            inverse_variance: config.noise_sigma.iter().map(|s| 1.0 / (s * s)).collect(),
            smoother,
            state_dim: n,
            control_dim: m,
            seed: 0,
            step: 0,
            state: vec![0.0; n],
            mean: vec![0.0; hm],
            pinned: Vec::new(),
            pinned_count: 0,
            samples: vec![Lanes::ZERO; lane_blocks * hm],
            costs: vec![0.0; padded],
            collided: vec![false; padded],
            weights: vec![0.0; padded],
            shares: vec![BlockShare::default(); lane_blocks],
            block_sums: vec![[0.0; FOLDED]; lane_blocks * hm],
            plan_sums: vec![[0.0; FOLDED]; hm],
            rollout_states: vec![Lanes::ZERO; lane_blocks * scratch_per_block],
            scratch_per_block,
            applied: vec![0.0; half_window * m],
            applied_count: 0,
            smoothing_input: vec![0.0; (half_window + h) * m],
            smoothing_output: vec![0.0; (half_window + h) * m],
            solution: Solution::new(h, m),
            backup: vec![0.0; hm],
            threads: Threads::new(config.threads)?,
            simd: Dispatch::new(config.vector_unit),
            bounds,
            dynamics,
            cost,
            config,
        })
    }
}

/// The bytes the planning step's buffers take for `config` (its K, H and recorded
/// rollouts) and dimensions m, n (None when the count overflows).
pub fn planning_memory(config: &MppiConfig, m: usize, n: usize) -> Option<u64> {
    let (k, h) = (config.samples, config.horizon);
    let lanes = k.div_ceil(LANES).checked_mul(LANES)? as u64;
    let real = std::mem::size_of::<Real>() as u64;
    // Samples (K × H × m), costs, flags and weights (K each), rollout states (2 n per
    // sample, and H × n more with recorded rollouts), per block of samples its share of
    // the weighting and its weighted sum (H × m folded entries), and the plan's sum over
    // the blocks (H × m folded entries).
    let states = scratch_per_block(config, n) as u64;
    let hm = (h as u64).checked_mul(m as u64)?;
    let per_sample = hm.checked_add(3 + states)?;
    let share = (std::mem::size_of::<BlockShare>() as u64).div_ceil(real);
    let folded = hm.checked_mul(FOLDED as u64)?;
    let per_block = folded.checked_add(share)?;
    lanes
        .checked_mul(per_sample)?
        .checked_add((lanes / LANES as u64).checked_mul(per_block)?)?
        .checked_add(folded)?
        .checked_mul(real)
}

/// The machine's available memory in bytes (Linux: `MemAvailable` in /proc/meminfo),
/// or None where it cannot be read.
pub fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// Lane vectors of rollout scratch per block of samples: two states for the rollout,
/// and the H reached states with recorded rollouts.
fn scratch_per_block(config: &MppiConfig, n: usize) -> usize {
    2 * n
        + if config.record_rollouts {
            config.horizon * n
        } else {
            0
        }
}

/// Refuses planning buffers larger than the machine's available memory, with the
/// numbers, before anything is allocated.
fn check_memory(config: &MppiConfig, m: usize, n: usize) -> Result<(), ConfigError> {
    let (k, h) = (config.samples, config.horizon);
    let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
    match (planning_memory(config, m, n), available_memory()) {
        (None, _) => Err(ConfigError::Invalid {
            field: "samples".into(),
            reason: format!("K = {k} and H = {h} give buffers too large to count"),
        }),
        (Some(need), Some(have)) if need > have => Err(ConfigError::Invalid {
            field: "samples".into(),
            reason: format!(
                "K = {k}, H = {h}, m = {m} need {:.1} GiB of planning buffers; the machine has {:.1} GiB available",
                gib(need),
                gib(have)
            ),
        }),
        _ => Ok(()),
    }
}

impl<D: Dynamics, C: Cost, W: WarmStart> Mppi<D, C, W> {
    /// Replaces the warm start (e.g. with a learned one). The config's `warm_start`
    /// field is then ignored.
    pub fn with_warm_start<V: WarmStart>(self, warm_start: V) -> Mppi<D, C, V> {
        let candidates = warm_start.max_candidates();
        assert!(
            candidates <= crate::MAX_CANDIDATES,
            "a warm start may offer at most MAX_CANDIDATES = {} candidates, not {candidates}",
            crate::MAX_CANDIDATES
        );
        let pinned = match candidates {
            0 => Vec::new(),
            c => vec![0.0; (1 + c) * self.mean.len()],
        };
        Mppi {
            pinned,
            pinned_count: 0,
            config: self.config,
            dynamics: self.dynamics,
            cost: self.cost,
            bounds: self.bounds,
            warm_start,
            smoother: self.smoother,
            state_dim: self.state_dim,
            control_dim: self.control_dim,
            mean_samples: self.mean_samples,
            inverse_variance: self.inverse_variance,
            seed: self.seed,
            step: self.step,
            state: self.state,
            mean: self.mean,
            samples: self.samples,
            costs: self.costs,
            collided: self.collided,
            weights: self.weights,
            rollout_states: self.rollout_states,
            scratch_per_block: self.scratch_per_block,
            shares: self.shares,
            block_sums: self.block_sums,
            plan_sums: self.plan_sums,
            applied: self.applied,
            applied_count: self.applied_count,
            smoothing_input: self.smoothing_input,
            smoothing_output: self.smoothing_output,
            solution: self.solution,
            backup: self.backup,
            threads: self.threads,
            simd: self.simd,
        }
    }

    /// The vector unit the rollouts run on: the widest the CPU has, up to
    /// [`MppiConfig::vector_unit`] (a cap).
    ///
    /// ```
    /// # use tmppi::{ControlBounds, Cost, Dynamics, Mppi, MppiConfig, Num, Stage, VectorUnit};
    /// # struct Line;
    /// # impl Dynamics for Line {
    /// #     fn state_dim(&self) -> usize { 1 }
    /// #     fn control_dim(&self) -> usize { 1 }
    /// #     fn control_bounds(&self) -> ControlBounds { ControlBounds::new(&[(-1.0, 1.0)]) }
    /// #     fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) { next[0] = x[0] + u[0]; }
    /// # }
    /// # struct Zero;
    /// # impl Cost for Zero {
    /// #     fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> { Stage::new(x[0] * 0.0) }
    /// # }
    /// let mppi = Mppi::new(MppiConfig { noise_sigma: vec![1.0], ..Default::default() }, Line, Zero)?;
    /// // The unit in use, by its real name: never one the CPU lacks.
    /// let name = mppi.vector_unit().to_string();
    /// assert_eq!(mppi.vector_unit(), VectorUnit::Avx512.available());
    /// assert!(["avx512", "avx2", "baseline"].contains(&name.as_str()));
    /// # Ok::<(), tmppi::ConfigError>(())
    /// ```
    pub fn vector_unit(&self) -> crate::VectorUnit {
        self.simd.unit()
    }

    /// The warm start.
    pub fn warm_start(&self) -> &W {
        &self.warm_start
    }

    /// The warm start, e.g. to feed a learned one its context before a step.
    pub fn warm_start_mut(&mut self) -> &mut W {
        &mut self.warm_start
    }

    /// The validated configuration.
    pub fn config(&self) -> &MppiConfig {
        &self.config
    }

    /// The dynamics.
    pub fn dynamics(&self) -> &D {
        &self.dynamics
    }

    /// The dynamics, for updating them between steps.
    pub fn dynamics_mut(&mut self) -> &mut D {
        &mut self.dynamics
    }

    /// The cost.
    pub fn cost(&self) -> &C {
        &self.cost
    }

    /// The cost, for updating it between steps (moving obstacles, a new reference).
    pub fn cost_mut(&mut self) -> &mut C {
        &mut self.cost
    }

    /// The control bounds every sample is clamped to.
    pub fn bounds(&self) -> &ControlBounds {
        &self.bounds
    }

    /// The mean U of the last iteration (H × m): the warm start's proposal after a
    /// one-iteration step.
    pub fn mean(&self) -> &[Real] {
        &self.mean
    }

    /// K: samples per iteration.
    pub fn sample_count(&self) -> usize {
        self.config.samples
    }

    /// Copies the clamped sample V_k of the last iteration (H × m row-major) into `out`.
    pub fn sample(&self, k: usize, out: &mut [Real]) {
        let hm = self.mean.len();
        let block = &self.samples[k / LANES * hm..(k / LANES + 1) * hm];
        for (o, lanes) in out.iter_mut().zip(block) {
            *o = lanes[k % LANES];
        }
    }

    /// The sample costs S of the last iteration.
    pub fn costs(&self) -> &[Real] {
        &self.costs[..self.config.samples]
    }

    /// The sample weights of the last iteration.
    pub fn weights(&self) -> &[Real] {
        &self.weights[..self.config.samples]
    }

    /// Whether each sample's rollout collided in the last iteration.
    pub fn collided(&self) -> &[bool] {
        &self.collided[..self.config.samples]
    }

    /// Copies the states sample `k` of the last iteration reached (H × n, after each
    /// control) into `out`, without simulating again; false (and `out` untouched) unless
    /// [`MppiConfig::record_rollouts`] is on.
    pub fn sampled_states(&self, k: usize, out: &mut [Real]) -> bool {
        let n = self.state_dim;
        if !self.config.record_rollouts {
            return false;
        }
        let per_block = self.scratch_per_block;
        let record =
            &self.rollout_states[k / LANES * per_block + 2 * n..(k / LANES + 1) * per_block];
        for (o, lanes) in out.iter_mut().zip(record) {
            *o = lanes[k % LANES];
        }
        true
    }

    /// Rolls out `controls` (H × m) from `state` and writes the H visited states
    /// (H × n, after each control) into `states`. For pictures and diagnostics; not on
    /// the planning path.
    pub fn rollout_states(&self, state: &[Real], controls: &[Real], states: &mut [Real]) {
        let n = self.state_dim;
        let m = self.control_dim;
        let mut current = state.to_vec();
        for (t, (u, next)) in controls
            .chunks_exact(m)
            .zip(states.chunks_exact_mut(n))
            .enumerate()
        {
            self.dynamics.step(&current, u, t, next);
            current.copy_from_slice(next);
        }
    }

    fn check_state(&self, state: &[Real]) -> Result<(), StateError> {
        if state.len() != self.state_dim {
            return Err(StateError::Dimension {
                expected: self.state_dim,
                found: state.len(),
            });
        }
        match state.iter().position(|x| !x.is_finite()) {
            Some(index) => Err(StateError::NonFinite {
                index,
                value: state[index],
            }),
            None => Ok(()),
        }
    }

    /// What the rollouts of `iteration` read; the first iteration's first samples are the
    /// pinned plans.
    fn rollout(&self, iteration: u64) -> Rollout<'_, D, C> {
        let pinned = match iteration {
            0 => &self.pinned[..self.pinned_count * self.mean.len()],
            _ => &[],
        };
        Rollout {
            dynamics: &self.dynamics,
            cost: &self.cost,
            bounds: &self.bounds,
            sigma: &self.config.noise_sigma,
            inverse_variance: &self.inverse_variance,
            control_cost: self.config.control_cost.then_some(self.config.temperature),
            mean: &self.mean,
            pinned,
            state: &self.state,
            mean_samples: self.mean_samples,
            seed: self.seed,
            step: self.step,
            iteration,
            control_dim: self.control_dim,
        }
    }

    /// Scores the warm start's mean and candidates without noise and makes the cheapest
    /// the mean (ties and non-finite costs keep the earlier one); returns its index.
    fn choose_candidate(&mut self) -> usize {
        let hm = self.mean.len();
        self.pinned_count = 0;
        if self.pinned.is_empty() {
            return 0;
        }
        let offered = self.warm_start.candidates();
        let capacity = self.pinned.len() / hm - 1;
        assert!(
            offered.len().is_multiple_of(hm) && offered.len() / hm <= capacity,
            "the warm start offered {} values: candidates must be whole plans of H × m = {hm}, \
             at most its max_candidates() = {capacity}",
            offered.len()
        );
        let rows = 1 + offered.len() / hm;
        self.pinned[..hm].copy_from_slice(&self.mean);
        self.bounds.clamp(&mut self.pinned[..hm]);
        // A candidate that is not finite is never a sample (a NaN would reach the plan
        // through a zero weight): its row repeats the mean's, it is not chosen, and it is
        // counted.
        let mut rejected = [false; crate::MAX_CANDIDATES + 1];
        self.solution.rejected_candidates = 0;
        for (i, candidate) in offered.chunks_exact(hm).enumerate() {
            let (mean, rest) = self.pinned.split_at_mut(hm);
            let row = &mut rest[i * hm..(i + 1) * hm];
            if candidate.iter().all(|x| x.is_finite()) {
                row.copy_from_slice(candidate);
                self.bounds.clamp(row);
            } else {
                row.copy_from_slice(mean);
                rejected[i + 1] = true;
                self.solution.rejected_candidates += 1;
            }
        }
        self.pinned_count = rows;
        // One block of samples holds them all; its buffers are free until `iterate`. The
        // plans are compared on their cost alone, without the control-cost term (which
        // depends on their offset from the mean).
        let (mut v, mut scratch) = (
            std::mem::take(&mut self.samples),
            std::mem::take(&mut self.rollout_states),
        );
        let rollout = Rollout {
            control_cost: None,
            ..self.rollout(0)
        };
        let (costs, _) = self.simd.run(Candidates {
            rollout: &rollout,
            rows,
            samples: &mut v[..hm],
            states: &mut scratch[..self.scratch_per_block],
        });
        (self.samples, self.rollout_states) = (v, scratch);
        let mut best = 0;
        for (i, &c) in costs.iter().enumerate().take(rows) {
            if !rejected[i] && c.is_finite() && (!costs[best].is_finite() || c < costs[best]) {
                best = i;
            }
        }
        if best != 0 {
            self.mean
                .copy_from_slice(&self.pinned[best * hm..(best + 1) * hm]);
        }
        best
    }

    /// One planning step from `state`: the warm start's mean (or the cheapest candidate),
    /// then per iteration `roll_out` (the samples drawn, rolled out and scored) and the
    /// weighted average. An error of `roll_out` ends the step and keeps the plan and the
    /// step counter as they were (so the next step draws the noise the failed one drew);
    /// the samples, costs and weights are the failed step's.
    fn plan<E>(
        &mut self,
        state: &[Real],
        mut roll_out: impl FnMut(&mut Self, u64) -> Result<(), E>,
    ) -> Result<&[Real], PlanError<E>> {
        self.check_state(state).map_err(PlanError::State)?;
        let started = Instant::now();
        self.state.copy_from_slice(state);
        let m = self.control_dim;
        self.warm_start
            .propose(state, &self.solution.plan, m, &mut self.mean);
        let mut status = Status::Planned;
        if self.mean.iter().any(|x| !x.is_finite()) {
            self.mean.copy_from_slice(&self.solution.plan);
            status = Status::WarmStartRejected;
        }
        self.solution.chosen_candidate = self.choose_candidate();
        self.backup.copy_from_slice(&self.solution.plan);
        self.solution.phases = PhaseTimes::default();
        (self.solution.pool_sections, self.solution.helped_sections) = (0, 0);
        for iteration in 0..self.config.iterations {
            if iteration > 0 {
                self.mean.copy_from_slice(&self.solution.plan);
            }
            let rolling = Instant::now();
            let rolled = roll_out(self, iteration as u64);
            self.solution.phases.roll_out += rolling.elapsed();
            if let Err(e) = rolled {
                self.solution.plan.copy_from_slice(&self.backup);
                return Err(PlanError::Problem(e));
            }
            if !self.average() {
                status = Status::NoFiniteCost;
                break;
            }
        }
        // Remember the applied control for smoothing: shift the history left by one.
        let a = self.applied.len();
        if a > 0 {
            self.applied.copy_within(m.., 0);
            self.applied[a - m..].copy_from_slice(&self.solution.plan[..m]);
            self.applied_count = (self.applied_count + 1).min(a / m);
        }
        self.step += 1;
        self.solution.status = status;
        self.solution.planning_time = started.elapsed();
        Ok(&self.solution.plan[..m])
    }

    /// One planning step from `state` with `problem` evaluating the rollouts, time-major,
    /// on the calling thread, in place of the planner's own dynamics and cost (which
    /// only give the dimensions and bounds); `buffers` are the step's K × n and K × m
    /// arrays. The samples are drawn exactly as [`Controller::command`] draws them.
    pub(crate) fn plan_batched<P: crate::BatchProblem>(
        &mut self,
        state: &[Real],
        problem: &mut P,
        buffers: &mut crate::batch::Buffers,
    ) -> Result<&[Real], PlanError<P::Error>> {
        self.plan(state, |mppi, iteration| {
            mppi.roll_out_batched(iteration, problem, buffers)
        })
    }

    /// [`Self::roll_out`] through a [`crate::BatchProblem`]: every block of samples drawn,
    /// then per horizon step one call for every sample's next state and one for their
    /// stage costs. No sample collides.
    fn roll_out_batched<P: crate::BatchProblem>(
        &mut self,
        iteration: u64,
        problem: &mut P,
        buffers: &mut crate::batch::Buffers,
    ) -> Result<(), P::Error> {
        let (hm, m, n) = (self.mean.len(), self.control_dim, self.state_dim);
        let k = self.config.samples;
        let mut samples = std::mem::take(&mut self.samples);
        let mut costs = std::mem::take(&mut self.costs);
        let rollout = self.rollout(iteration);
        let crate::batch::Buffers {
            states,
            next,
            controls,
            stage,
            around_mean,
        } = buffers;
        for (b, v) in samples.chunks_exact_mut(hm).enumerate() {
            around_mean[b] = rollout.draw(b * LANES, v);
        }
        for x in states.chunks_exact_mut(n) {
            x.copy_from_slice(rollout.state);
        }
        costs.fill(0.0);
        let result = (|| {
            for t in 0..hm / m {
                for (j, u) in controls.chunks_exact_mut(m).enumerate() {
                    let block = &samples[(j / LANES) * hm..];
                    for (i, u_i) in u.iter_mut().enumerate() {
                        *u_i = block[t * m + i][j % LANES];
                    }
                }
                problem.step(t, states, controls, next)?;
                problem.stage_costs(t, next, controls, stage)?;
                for (total, &c) in costs[..k].iter_mut().zip(stage.iter()) {
                    *total += c;
                }
                std::mem::swap(states, next);
            }
            if problem.terminal_costs(states, stage)? {
                for (total, &c) in costs[..k].iter_mut().zip(stage.iter()) {
                    *total += c;
                }
            }
            Ok(())
        })();
        if result.is_ok() && rollout.control_cost.is_some() {
            for (b, v) in samples.chunks_exact(hm).enumerate() {
                let mut term = Lanes::ZERO;
                rollout.add_control_cost(v, &around_mean[b], &mut term);
                for (l, total) in costs[b * LANES..(b + 1) * LANES].iter_mut().enumerate() {
                    *total += term[l];
                }
            }
        }
        if result.is_ok() {
            self.simd.run(Weigh {
                first: 0,
                samples: &samples,
                costs: &costs,
                shares: Shares::new(
                    &self.config,
                    hm,
                    &mut self.weights,
                    &mut self.shares,
                    &mut self.block_sums,
                ),
            });
        }
        (self.samples, self.costs) = (samples, costs);
        self.collided.fill(false);
        result
    }

    /// Samples and rolls out once around `self.mean` with the problem's own dynamics
    /// and cost: the samples, their costs and collision flags.
    fn roll_out(&mut self, iteration: u64) {
        let blocks_per_chunk = self.config.chunk_size.div_ceil(LANES);
        let per_block = self.scratch_per_block;
        let (mut samples, mut costs, mut collided, mut states) = (
            std::mem::take(&mut self.samples),
            std::mem::take(&mut self.costs),
            std::mem::take(&mut self.collided),
            std::mem::take(&mut self.rollout_states),
        );
        let (mut exps, mut block_shares, mut sums) = (
            std::mem::take(&mut self.weights),
            std::mem::take(&mut self.shares),
            std::mem::take(&mut self.block_sums),
        );
        let rollout = self.rollout(iteration);
        let simd = self.simd;
        let blocks = Blocks {
            rollout: &rollout,
            first: 0,
            per_block,
            samples: &mut samples,
            costs: &mut costs,
            collided: &mut collided,
            states: &mut states,
        };
        let shares = Shares::new(
            &self.config,
            self.mean.len(),
            &mut exps,
            &mut block_shares,
            &mut sums,
        );
        // Work items of at most `blocks_per_chunk` blocks, each drawn, rolled out and
        // scored in order, then weighed, in code compiled for the vector unit.
        let chunks = Chunks {
            blocks,
            shares,
            per_chunk: blocks_per_chunk,
        };
        let helped = self
            .threads
            .run(chunks, &|c: Chunks<'_, '_, D, C>| c.run(simd));
        self.count_section(helped);
        (self.samples, self.costs, self.collided, self.rollout_states) =
            (samples, costs, collided, states);
        (self.weights, self.shares, self.block_sums) = (exps, block_shares, sums);
    }

    /// Counts a parallel section in the solution, if the own pool shared it out
    /// ([`Threads::run`]'s answer).
    fn count_section(&mut self, helped: Option<bool>) {
        if let Some(helped) = helped {
            self.solution.pool_sections += 1;
            self.solution.helped_sections += u32::from(helped);
        }
    }

    /// Weights the rolled-out samples and averages them, from the blocks' shares of the
    /// weighting and their weighted sums ([`crate::weights`]); returns whether any sample
    /// had a finite cost (then `solution.plan` holds the new weighted mean).
    fn average(&mut self) -> bool {
        let (hm, m, simd) = (self.mean.len(), self.control_dim, self.simd);
        let k = self.config.samples;
        let weighing = Instant::now();
        let stats = combine(&mut self.shares, 1.0 / self.config.temperature);
        let exps = self.weights.as_chunks_mut::<LANES>().0;
        for (block, share) in exps.iter_mut().zip(&self.shares) {
            share.normalise(block);
        }
        self.solution.phases.weights += weighing.elapsed();
        let collisions = self.collided[..k].iter().filter(|&&c| c).count();
        let s = &mut self.solution;
        s.finite_samples = stats.finite;
        s.min_cost = stats.min_cost;
        s.mean_cost = stats.mean_cost;
        s.effective_sample_size = stats.effective_sample_size;
        s.collision_share = collisions as Real / k as Real;
        if stats.finite == 0 {
            return false;
        }
        let summing = Instant::now();
        simd.run(PlanSum {
            shares: &self.shares,
            block_sums: &self.block_sums,
            sums: &mut self.plan_sums,
            plan: &mut self.solution.plan,
        });
        let plan = &mut self.solution.plan;
        if let Some(sg) = &self.smoother {
            let a = self.applied_count * m;
            let input = &mut self.smoothing_input[..a + hm];
            input[..a].copy_from_slice(&self.applied[self.applied.len() - a..]);
            input[a..].copy_from_slice(plan);
            let output = &mut self.smoothing_output[..a + hm];
            sg.smooth(input, m, output);
            plan.copy_from_slice(&output[a..]);
        }
        // A convex combination of clamped samples lies inside the bounds up to rounding
        // (and smoothing may overshoot): clamp so the plan is always admissible.
        self.bounds.clamp(plan);
        self.solution.phases.sum += summing.elapsed();
        true
    }

    /// Draws the last iteration's samples again as the planning step drew them (the
    /// counter-based normals, the mean, the clamp), on this thread and into a buffer of
    /// its own, and returns how long that took: the noise's part of
    /// [`PhaseTimes::roll_out`], for `tmppi bench`'s split of a step. Changes nothing.
    pub fn time_noise(&self) -> Duration {
        let mut samples = vec![Lanes::ZERO; self.samples.len()];
        let mut rollout = self.rollout(self.config.iterations as u64 - 1);
        // The step counter has moved on to the next step.
        rollout.step = self.step.saturating_sub(1);
        // Once untimed, so the buffer's pages are mapped and the caches warm as in a step.
        self.simd.run(Draws {
            rollout: &rollout,
            samples: &mut samples,
        });
        let started = Instant::now();
        self.simd.run(Draws {
            rollout: &rollout,
            samples: &mut samples,
        });
        let elapsed = started.elapsed();
        std::hint::black_box(&samples);
        elapsed
    }
}

/// Everything one sample's rollout reads, shared by the parallel workers.
struct Rollout<'a, D, C> {
    dynamics: &'a D,
    cost: &'a C,
    bounds: &'a ControlBounds,
    sigma: &'a [Real],
    inverse_variance: &'a [Real],
    /// λ, when the control-cost term is on.
    control_cost: Option<Real>,
    mean: &'a [Real],
    /// Plans (H × m each) that replace the first samples, without noise.
    pinned: &'a [Real],
    state: &'a [Real],
    mean_samples: usize,
    seed: u64,
    step: u64,
    iteration: u64,
    control_dim: usize,
}

impl<D, C> Rollout<'_, D, C> {
    /// Draws the block of samples `first ..= first + LANES − 1` into `v` (clamped, the
    /// pinned plans in their rows); returns 1 for the lanes sampled around the mean and 0
    /// for the pure-noise ones.
    #[inline(always)]
    fn draw(&self, first: usize, v: &mut [Lanes]) -> Lanes {
        let m = self.control_dim;
        let keys = each(|l| stream_key(self.seed, self.step, self.iteration, (first + l) as u64));
        fill_normal_lanes(&keys, v);
        let around_mean = Lanes::from_fn(|l| {
            if first + l < self.mean_samples {
                1.0
            } else {
                0.0
            }
        });
        // The common control counts with the count known to the compiler, which then
        // keeps each control's σ and bounds in registers across the horizon.
        match m {
            1 => self.centre_and_clamp(1, &around_mean, v),
            2 => self.centre_and_clamp(2, &around_mean, v),
            3 => self.centre_and_clamp(3, &around_mean, v),
            4 => self.centre_and_clamp(4, &around_mean, v),
            _ => self.centre_and_clamp(m, &around_mean, v),
        }
        if first * v.len() < self.pinned.len() {
            let rows = self.pinned.chunks_exact(v.len()).skip(first).take(LANES);
            for (l, row) in rows.enumerate() {
                set_lane(v, l, row);
            }
        }
        around_mean
    }

    /// V = clamp(centre + σ ε) for a block of normals ε (`v`, H × m lane vectors), the
    /// centre the mean in the lanes sampled around it and 0 in the others. Inlined, so
    /// that a constant `m` compiles to code for that count.
    #[inline(always)]
    fn centre_and_clamp(&self, m: usize, around_mean: &Lanes, v: &mut [Lanes]) {
        let (lower, upper, sigma) = (
            &self.bounds.lower[..m],
            &self.bounds.upper[..m],
            &self.sigma[..m],
        );
        for (u_t, mean_t) in v.chunks_exact_mut(m).zip(self.mean.chunks_exact(m)) {
            for i in 0..m {
                centre_and_clamp_entry(
                    &mut u_t[i],
                    around_mean,
                    mean_t[i],
                    sigma[i],
                    lower[i],
                    upper[i],
                );
            }
        }
    }

    /// Adds the control-cost term λ Σ_t U_tᵀ Σ⁻¹ ε_t (ε the effective, post-clamp noise
    /// V − centre) of the block `v` to `total`, if it is on.
    #[inline(always)]
    fn add_control_cost(&self, v: &[Lanes], around_mean: &Lanes, total: &mut Lanes) {
        let Some(lambda) = self.control_cost else {
            return;
        };
        let m = self.control_dim;
        let mut term = Lanes::ZERO;
        for (u_t, mean_t) in v.chunks_exact(m).zip(self.mean.chunks_exact(m)) {
            for i in 0..m {
                let scale = mean_t[i] * self.inverse_variance[i];
                for l in 0..LANES {
                    term[l] = scale.mul_add(u_t[i][l] - around_mean[l] * mean_t[i], term[l]);
                }
            }
        }
        for l in 0..LANES {
            total[l] += lambda * term[l];
        }
    }
}

/// Writes the plan `row` (H × m) into lane `l` of the block `v`.
#[inline(always)]
fn set_lane(v: &mut [Lanes], l: usize, row: &[Real]) {
    for (u, &x) in v.iter_mut().zip(row) {
        u[l] = x;
    }
}

/// One control's entry of a block: u = clamp(centre + σ u), the centre the mean where
/// `around_mean` is 1 and 0 where it is 0.
#[inline(always)]
fn centre_and_clamp_entry(
    u: &mut Lanes,
    around_mean: &Lanes,
    mean: Real,
    sigma: Real,
    lo: Real,
    hi: Real,
) {
    for l in 0..LANES {
        // (The mean is finite, so 0 · mean = 0.) `clamp` compiles to one min and one
        // max per lane.
        let centre = around_mean[l] * mean;
        u[l] = sigma.mul_add(u[l], centre).clamp(lo, hi);
    }
}

impl<D: Dynamics, C: Cost> Rollout<'_, D, C> {
    /// Draws the block of samples `first ..= first + LANES − 1` into `v` (clamped), rolls
    /// them out and returns their costs S and collision flags.
    #[inline(always)]
    fn block(
        &self,
        first: usize,
        v: &mut [Lanes],
        scratch: &mut [Lanes],
    ) -> (Lanes, [bool; LANES]) {
        let around_mean = self.draw(first, v);
        self.roll(v, &around_mean, scratch)
    }

    /// Rolls out the drawn block `v` and returns its costs S and collision flags
    /// (`around_mean` as [`Rollout::draw`] returned it).
    #[inline(always)]
    fn roll(
        &self,
        v: &[Lanes],
        around_mean: &Lanes,
        scratch: &mut [Lanes],
    ) -> (Lanes, [bool; LANES]) {
        let m = self.control_dim;
        let n = self.state.len();
        let (pair, record) = scratch.split_at_mut(2 * n);
        let (mut current, mut next) = pair.split_at_mut(n);
        for (lanes, &x) in current.iter_mut().zip(self.state) {
            *lanes = Lanes::splat(x);
        }
        let mut total = Lanes::ZERO;
        let mut collided = Mask::splat(false);
        for (t, u) in v.chunks_exact(m).enumerate() {
            self.dynamics.step_lanes(current, u, t, next);
            if !record.is_empty() {
                record[t * n..(t + 1) * n].copy_from_slice(next);
            }
            let stage = self.cost.stage_lanes(next, u, t);
            total += stage.cost;
            collided |= stage.collided;
            std::mem::swap(&mut current, &mut next);
        }
        total += self.cost.terminal_lanes(current);
        self.add_control_cost(v, around_mean, &mut total);
        (total, collided.to_bools())
    }
}

/// The warm start's candidates ([`Mppi::choose_candidate`]), rolled out in one lane
/// block without noise: lane l holds pinned row l, the lanes past the `rows` rows repeat
/// the last (their costs are not read). Nothing is drawn, since every lane read is a
/// pinned row, and the control-cost term is off here, so no lane is "around the mean".
struct Candidates<'a, 'r, D, C> {
    rollout: &'a Rollout<'r, D, C>,
    rows: usize,
    /// H × m lane vectors.
    samples: &'a mut [Lanes],
    states: &'a mut [Lanes],
}

impl<D: Dynamics, C: Cost> Kernel for Candidates<'_, '_, D, C> {
    type Output = (Lanes, [bool; LANES]);
    #[inline(always)]
    fn run(self) -> Self::Output {
        let hm = self.samples.len();
        for l in 0..LANES {
            let row = &self.rollout.pinned[l.min(self.rows - 1) * hm..][..hm];
            set_lane(self.samples, l, row);
        }
        self.rollout.roll(self.samples, &Lanes::ZERO, self.states)
    }
}

/// Lane blocks of samples drawn, rolled out and scored in order (a work item): `samples`
/// holds their controls (H × m lane vectors each), `costs` and `collided` get their
/// results, `states` holds `per_block` lane vectors of scratch each.
struct Blocks<'a, 'r, D, C> {
    rollout: &'a Rollout<'r, D, C>,
    /// The index of the first block.
    first: usize,
    per_block: usize,
    samples: &'a mut [Lanes],
    costs: &'a mut [Real],
    collided: &'a mut [bool],
    states: &'a mut [Lanes],
}

impl<D: Dynamics, C: Cost> Kernel for &mut Blocks<'_, '_, D, C> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let hm = self.rollout.mean.len();
        for (b, (((v, cost), hit), scratch)) in self
            .samples
            .chunks_exact_mut(hm)
            .zip(self.costs.as_chunks_mut().0)
            .zip(self.collided.as_chunks_mut().0)
            .zip(self.states.chunks_exact_mut(self.per_block))
            .enumerate()
        {
            let (block_cost, block_hit) = self.rollout.block((self.first + b) * LANES, v, scratch);
            (*cost, *hit) = (block_cost.0, block_hit);
        }
    }
}

impl<'a, D, C> Blocks<'a, '_, D, C> {
    /// The first `count` blocks, and the rest.
    fn split_at(self, count: usize) -> (Self, Self) {
        let hm = self.rollout.mean.len();
        let (samples, later_samples) = self.samples.split_at_mut(count * hm);
        let (costs, later_costs) = self.costs.split_at_mut(count * LANES);
        let (collided, later_collided) = self.collided.split_at_mut(count * LANES);
        let (states, later_states) = self.states.split_at_mut(count * self.per_block);
        let first = Self {
            samples,
            costs,
            collided,
            states,
            ..self
        };
        let rest = Self {
            first: self.first + count,
            samples: later_samples,
            costs: later_costs,
            collided: later_collided,
            states: later_states,
            ..self
        };
        (first, rest)
    }
}

/// Lane blocks of samples weighed ([`Shares::weigh`]): `samples` holds their controls (H ×
/// m lane vectors each), `costs` their costs; the first is block `first`.
struct Weigh<'a> {
    first: usize,
    samples: &'a [Lanes],
    costs: &'a [Real],
    shares: Shares<'a>,
}

impl Kernel for Weigh<'_> {
    type Output = ();
    #[inline(always)]
    fn run(mut self) {
        for (b, (v, cost)) in self
            .samples
            .chunks_exact(self.shares.hm)
            .zip(self.costs.as_chunks().0)
            .enumerate()
        {
            self.shares.weigh(b, (self.first + b) * LANES, cost, v);
        }
    }
}

/// Where a run of lane blocks goes as each is weighed ([`crate::weights`]): its e_k, its
/// share of the weighting and its weighted sum Σ e_k V_k.
struct Shares<'a> {
    /// K: the lanes of later samples (the last block's padding) get no weight.
    sample_count: usize,
    /// 1/λ.
    inv_temperature: Real,
    /// H × m.
    hm: usize,
    /// `LANES` per block.
    exps: &'a mut [Real],
    /// One per block.
    blocks: &'a mut [BlockShare],
    /// H × m per block.
    sums: &'a mut [Folded],
}

impl<'a> Shares<'a> {
    /// Where the blocks of a step's K = `config.samples` samples (H × m = `hm` entries
    /// each) are weighed at `config.temperature`.
    fn new(
        config: &MppiConfig,
        hm: usize,
        exps: &'a mut [Real],
        blocks: &'a mut [BlockShare],
        sums: &'a mut [Folded],
    ) -> Self {
        Self {
            sample_count: config.samples,
            inv_temperature: 1.0 / config.temperature,
            hm,
            exps,
            blocks,
            sums,
        }
    }

    /// Weighs block `b` of the run, whose first sample is `first`, from its costs and
    /// its samples `v` (H × m lane vectors).
    #[inline(always)]
    fn weigh(&mut self, b: usize, first: usize, costs: &[Real; LANES], v: &[Lanes]) {
        let valid = self.sample_count.saturating_sub(first).min(LANES);
        let (share, exps) = weigh_block(costs, valid, self.inv_temperature);
        self.exps.as_chunks_mut::<LANES>().0[b] = exps;
        // A block without a finite cost weighs 0, and the plan's sum skips it unread.
        if share.finite() > 0 {
            let sums = &mut self.sums[b * self.hm..(b + 1) * self.hm];
            for (sum, u) in sums.iter_mut().zip(v) {
                // Each entry's lanes as vectors: `u` hidden from the optimiser (which
                // would otherwise vectorise across the entries, a load per lane), and the
                // result built in a local (a store into `sums` might alias `u`, as far as
                // the compiler knows).
                let u = std::hint::black_box(u);
                let mut folded = [0.0; FOLDED];
                for l in 0..FOLDED {
                    folded[l] = exps[l + FOLDED].mul_add(u[l + FOLDED], exps[l] * u[l]);
                }
                *sum = folded;
            }
        }
        self.blocks[b] = share;
    }

    /// The first `count` blocks, and the rest.
    fn split_at(self, count: usize) -> (Self, Self) {
        let (exps, later_exps) = self.exps.split_at_mut(count * LANES);
        let (blocks, later_blocks) = self.blocks.split_at_mut(count);
        let (sums, later_sums) = self.sums.split_at_mut(count * self.hm);
        let first = Self {
            exps,
            blocks,
            sums,
            ..self
        };
        let rest = Self {
            exps: later_exps,
            blocks: later_blocks,
            sums: later_sums,
            ..self
        };
        (first, rest)
    }
}

/// [`Blocks`] and their [`Shares`] as parallel work items of at most `per_chunk` blocks.
struct Chunks<'a, 'r, D, C> {
    blocks: Blocks<'a, 'r, D, C>,
    shares: Shares<'a>,
    per_chunk: usize,
}

impl<D: Dynamics, C: Cost> Chunks<'_, '_, D, C> {
    /// Draws, rolls out and scores the blocks, then weighs them (their samples in this
    /// core's cache, if not in its L1), each in code compiled for `simd`'s vector unit.
    fn run(mut self, simd: Dispatch) {
        simd.run(&mut self.blocks);
        simd.run(Weigh {
            first: self.blocks.first,
            samples: self.blocks.samples,
            costs: self.blocks.costs,
            shares: self.shares,
        });
    }
}

impl<D: Dynamics, C: Cost> Parts for Chunks<'_, '_, D, C> {
    fn count(&self) -> usize {
        (self.blocks.costs.len() / LANES).div_ceil(self.per_chunk)
    }

    /// Splits at the block nearest the share `mid / count` rather than at a chunk's
    /// edge, so that the halves are equal to a block and no item exceeds `per_chunk`.
    fn split(self, mid: usize) -> (Self, Self) {
        let (per_chunk, count) = (self.per_chunk, self.count());
        let blocks = self.blocks.costs.len() / LANES;
        let at = blocks * mid / count;
        let (first, rest) = self.blocks.split_at(at);
        let (first_shares, rest_shares) = self.shares.split_at(at);
        (
            Self {
                blocks: first,
                shares: first_shares,
                per_chunk,
            },
            Self {
                blocks: rest,
                shares: rest_shares,
                per_chunk,
            },
        )
    }
}

/// U* = Σ_b c_b Σ_{k∈b} e_k V_k: per entry and folded lane over the blocks in order
/// (into `sums`), then the lanes of each entry ([`pairwise_sum`]). A block of weight 0
/// is skipped: it would add exact zeros (the sums start at +0 and never become −0, so
/// adding ±0 changes no bit), and at racing's K = 10000 all but a few dozen of the 625
/// blocks weigh 0.
struct PlanSum<'a> {
    shares: &'a [BlockShare],
    block_sums: &'a [Folded],
    /// H × m.
    sums: &'a mut [Folded],
    plan: &'a mut [Real],
}

/// Blocks of [`PlanSum`] taken at a time: their sums (H × m × 32 bytes each) stay in the
/// core's cache while every entry's run over them reads them.
const TILE: usize = 64;

/// Entries of [`PlanSum`] summed at a time: that many independent chains of additions
/// over the blocks instead of one.
const ENTRIES: usize = 8;

impl Kernel for PlanSum<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let hm = self.plan.len();
        self.sums.fill([0.0; FOLDED]);
        for (shares, block_sums) in self
            .shares
            .chunks(TILE)
            .zip(self.block_sums.chunks(TILE * hm))
        {
            let (groups, rest) = self.sums.as_chunks_mut::<ENTRIES>();
            let first = groups.len() * ENTRIES;
            for (g, sums) in groups.iter_mut().enumerate() {
                add_blocks(sums, shares, block_sums, hm, g * ENTRIES);
            }
            for (j, sum) in rest.iter_mut().enumerate() {
                add_blocks(std::array::from_mut(sum), shares, block_sums, hm, first + j);
            }
        }
        for (p, &sum) in self.plan.iter_mut().zip(self.sums.iter()) {
            *p = pairwise_sum(sum);
        }
    }
}

/// Adds c_b times entries `first ..= first + N − 1` of each block's sums to `sums`, over
/// the blocks in order: N entries' lanes as one flat run, so that the compiler's vectors
/// hold consecutive lanes, not one lane of each entry.
#[inline(always)]
fn add_blocks<const N: usize>(
    sums: &mut [Folded; N],
    shares: &[BlockShare],
    block_sums: &[Folded],
    hm: usize,
    first: usize,
) {
    let mut sum = *sums;
    for (share, block) in shares.iter().zip(block_sums.chunks_exact(hm)) {
        let c = share.scale();
        if c == 0.0 {
            continue;
        }
        let x: &[Folded; N] = block[first..first + N].try_into().expect("N entries");
        let (sum, x) = (sum.as_flattened_mut(), x.as_flattened());
        for i in 0..N * FOLDED {
            sum[i] = c.mul_add(x[i], sum[i]);
        }
    }
    // (Hidden: otherwise the compiler keeps the sums transposed for the lane sums that
    // follow, and pays a shuffle per lane in every block instead.)
    *sums = std::hint::black_box(sum);
}

/// Every block of samples drawn ([`Rollout::draw`]) and nothing else, for
/// [`Mppi::time_noise`].
struct Draws<'a, 'r, D, C> {
    rollout: &'a Rollout<'r, D, C>,
    samples: &'a mut [Lanes],
}

impl<D, C> Kernel for Draws<'_, '_, D, C> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let hm = self.rollout.mean.len();
        for (b, v) in self.samples.chunks_exact_mut(hm).enumerate() {
            std::hint::black_box(self.rollout.draw(b * LANES, v));
        }
    }
}

impl<D: Dynamics, C: Cost, W: WarmStart> Controller for Mppi<D, C, W> {
    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        self.step = 0;
        self.applied_count = 0;
        self.warm_start.reset();
        let h = self.solution.horizon();
        self.solution = Solution::new(h, self.control_dim);
    }

    fn command(&mut self, state: &[Real]) -> Result<&[Real], StateError> {
        let native = |mppi: &mut Self, iteration| {
            mppi.roll_out(iteration);
            Ok::<(), std::convert::Infallible>(())
        };
        self.plan(state, native).map_err(|e| match e {
            PlanError::State(e) => e,
            PlanError::Problem(never) => match never {},
        })
    }

    fn solution(&self) -> &Solution {
        &self.solution
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::size_of_val;

    #[test]
    fn planning_memory_counts_every_buffer_of_the_step() {
        for (samples, horizon, record_rollouts) in
            [(1, 1, false), (300, 30, false), (1000, 50, true)]
        {
            let config = MppiConfig {
                samples,
                horizon,
                record_rollouts,
                ..Default::default()
            };
            let mppi = Mppi::new(
                config.clone(),
                crate::demo::Unicycle,
                crate::demo::RingDiscs::default(),
            )
            .unwrap();
            let allocated = [
                size_of_val(&mppi.samples[..]),
                size_of_val(&mppi.costs[..]),
                size_of_val(&mppi.collided[..]),
                size_of_val(&mppi.weights[..]),
                size_of_val(&mppi.rollout_states[..]),
                size_of_val(&mppi.shares[..]),
                size_of_val(&mppi.block_sums[..]),
                size_of_val(&mppi.plan_sums[..]),
            ]
            .iter()
            .sum::<usize>() as u64;
            let counted = planning_memory(&config, 2, 3).unwrap();
            assert!(
                counted >= allocated && counted <= allocated + allocated / 10,
                "K = {samples}, H = {horizon}: {counted} bytes counted, {allocated} allocated"
            );
        }
    }
}
