//! The MPPI controller: `Mppi` and its planning step.
//!
//! The step's parts live in child modules, one concept each: `solution` what a step
//! returns, `memory` what its buffers take, `rollout` the lane kernels that draw, roll
//! out and score the samples, `reduce` the weighing and the plan's sum, and `batched`
//! the path where a `BatchProblem` evaluates the samples instead.
//!
//! # The planning step
//!
//! `Mppi::command(state)`:
//!
//! 1. checks the state (length, finiteness) — the only way `command` fails;
//! 2. asks the `WarmStart` for the mean U (a non-finite proposal is replaced by the
//!    previous plan, status `WarmStartRejected`); if the warm start offers candidates
//!    this step (`WarmStart::candidates`, at most `MAX_CANDIDATES` = 7),
//!    `pin_candidates` writes the mean and each candidate into the `pinned` plans,
//!    `score_candidates` scores them without noise in one lane block (`Candidates`,
//!    which writes them into the block and calls `Rollout::roll`; `BatchMppi` through its
//!    problem instead) and `pick_candidate` makes the cheapest the mean
//!    (`Solution::chosen_candidate`); the first iteration's first samples are then those
//!    plans, exactly. With `MppiConfig::sample_null_action` the next sample of every
//!    iteration is the zero plan (clamped), pinned the same way;
//! 3. per iteration, in parallel over chunks of `chunk_size` samples (rounded up to
//!    blocks of `LANES` = 16): the samples of a block live in structure-of-arrays
//!    layout (one `Lanes` = `[Real; 16]` per control entry and per state entry), so
//!    every loop over the lanes compiles to SIMD. Lane l of block b is sample k = 16b + l;
//!    it draws its noise from its own stream, seeded by `stream_key(seed, step,
//!    iteration, k)` (`noise::fill_normal_lanes`: xoshiro128+ on 32-bit lanes, seeded
//!    with two SplitMix64 words, Box–Muller with branch-free polynomials, the same bits
//!    as the scalar `NormalStream::fill`), is
//!    centred on U (or on zero for the last ρK samples) and clamped, and the block is
//!    rolled out and scored in one pass, step by step: `Dynamics::step_lanes` then
//!    `Cost::stage_lanes` (by default the model's generic `step::<Lanes>` and
//!    `stage::<Lanes>`; the engine adds each `Stage`'s cost and ors its collision
//!    flags), then `Cost::terminal_lanes` and the optional control-cost term. A work
//!    item is a `Blocks` kernel run by `simd::Dispatch` (below);
//! 4. weighs each block in the same section, after the thread's run of blocks is scored,
//!    on the same thread and vector unit (`Weigh` kernel, `weights::weigh_block`): e_k = exp(−(S_k − m_b)/λ)
//!    against the block's own minimum m_b (non-finite costs and padding → 0; a
//!    branch-free polynomial exp), the block's Z_b = Σ e_k and its weighted sum
//!    Σ e_k V_k per entry, folded to 8 lanes (`FOLDED`);
//! 5. combines the blocks in order (`weights::combine`): with m = min m_b, the block
//!    factor c_b = exp(−(m_b − m)/λ) / Σ_b exp(−(m_b − m)/λ) Z_b turns e_k into the
//!    weights w_k = exp(−(S_k − m)/λ)/Z (none finite → previous plan kept, status
//!    `NoFiniteCost`), and U* = Σ_b c_b Σ e_k V_k (`PlanSum`, per folded lane, then the
//!    lanes pairwise) — every sum in a fixed order, so neither thread count, chunk size
//!    nor the vector unit changes a bit, and the section's serial tail is a sum over
//!    blocks, not samples;
//! 6. optionally Savitzky–Golay smooths [last applied controls ‖ plan], clamps the plan.
//!
//! - `MppiConfig::threads` picks `threads::Threads`: `Some(1)` the calling thread alone;
//!   `Some(n)` the planner's own `micropool` pool of n − 1 helpers, started in
//!   `Mppi::new`, with the calling thread working too (helpers spin a while before they
//!   sleep; a panic in a section is caught and handed on, since that pool would abort);
//!   `None` `rayon::join` on the pool it is called on. A parallel section is a `Parts`
//!   (the rollouts' `Chunks` of at most `chunk_size` samples, weighed as they go: one
//!   section per iteration) split in equal halves and joined: on rayon down to single
//!   parts, on the own pool into one run of consecutive parts per thread; the rollouts
//!   run on the calling thread when they are a single work item.
//!   `MppiConfig::record_rollouts` keeps each
//!   block's H reached states next to its ping-pong scratch (`scratch_per_block`), read by
//!   `Mppi::sampled_states`.
//! - All buffers live in `Mppi` and are sized in `Mppi::new` (which refuses dimensions 0
//!   and buffers beyond `available_memory()`);
//!   `crates/tmppi/tests/allocation.rs` checks that 100 steps allocate nothing
//!   (`crates/tmppi-envs/tests/allocation.rs` the same for the tasks).
//! - Time-varying costs (moving obstacles, a racing reference) are updated between steps
//!   through `Mppi::cost_mut()`; the cost sees the horizon index `t` of each stage.
//! - `Mppi<D, C, W>` is generic over its warm start (`W = Box<dyn WarmStart>` by default,
//!   built from `MppiConfig::warm_start`); `Mppi::with_warm_start` swaps in another one,
//!   so the learned warm start needs no downcasting.
//!
//! # Speed without unsafe code in the project or nightly SIMD
//!
//! - `num`: the number type `Num` a model is written against, implemented by `Real` and
//!   by `Lanes` (16 values; every operation a loop over the lanes of the scalar one, so
//!   the two agree bit for bit), with masks (`Mask`: 0.0 / 1.0 in float lanes, `|` a
//!   max and `&` a min — integer masks make the compiler vectorise a `hit |= …` loop
//!   across its iterations instead of across the lanes), `select`, and the
//!   fast-math functions. `problem::check_lanes` compares a model's lane path with its
//!   scalar one.
//! - `fastmath` (`sin_cos`, `wrap_angle`) and the noise's logarithm (`ln_unit`) are
//!   straight-line arithmetic with selects instead of branches; field lookups compute the
//!   cell index in SIMD (an f32 → integer conversion through the mantissa bits, since `as`
//!   casts do not vectorise) and load one 32-bit cell per lane.
//! - `simd`: the vector unit, chosen at run time. `Dispatch::new(config.vector_unit)`
//!   checks the CPU once (pulp's `V4`/`V3`: AVX-512, AVX2; else the SSE2 baseline), and
//!   `Dispatch::run(kernel)` runs a `Kernel` (`Blocks`, `Weigh`, `PlanSum`) inside a function
//!   compiled with those features (pulp's `vectorize`, which holds the `unsafe` call).
//!   Only code inlined into it gets the features, so the kernels, `Num`'s operations and
//!   the models' `step`/`stage` are `#[inline(always)]` (a closure would not do: its
//!   body is a function of its own). `Dispatch` and `Kernel` are public: tmppi-learn's
//!   `infer` runs its two matrix products through them. There is no `target-cpu` flag
//!   anywhere; the plans
//!   are the same bits on every unit (Rust never contracts a·b + c into an FMA; `floor`
//!   and `sqrt` are exact; `min`/`max` are compare-and-select, since `f32::min`'s choice
//!   between −0 and +0 differs between scalar and vector code), which
//!   `crates/tmppi-envs/tests/determinism.rs` and `crates/tmppi/tests/mppi.rs` pin.
//! - The project's crates use one codegen unit (root `Cargo.toml`), so the generic
//!   kernels, instantiated where they are used, are inlined the same way whatever else
//!   the crate contains.

mod batched;
mod memory;
mod reduce;
mod rollout;
mod solution;

pub use batched::{BatchMppi, BatchProblem};
pub use memory::{MemoryShortfall, available_memory, memory_shortfall, planning_memory};
pub use solution::{Controller, PhaseTimes, PlanError, Solution, StateError, Status};

use std::time::{Duration, Instant};

use crate::simd::Dispatch;
use crate::smoothing::SavitzkyGolay;
use crate::threads::Threads;
use crate::weights::{BlockShare, combine};
use crate::{
    ConfigError, ControlBounds, Cost, Dynamics, LANES, Lanes, MAX_BLOCKS_TOGETHER, MppiConfig,
    Real, WarmStart,
};
use memory::{check_memory, scratch_per_block};
use reduce::{PlanSum, Shares};
use rollout::{Blocks, Candidates, Chunks, Draws, Rollout};

/// Lanes of a block's weighted sum Σ e_k V_k per entry: lane l holds samples l and
/// l + 8 of the block, (e V)_l + (e V)_{l+8} (one vertical addition of vector halves).
/// The sum over the blocks keeps the lanes apart until the end: a sum across the lanes
/// of a vector takes a shuffle per step, and per block and entry it cost more than the
/// rest of the weighted sum.
const FOLDED: usize = LANES / 2;

/// One entry of a block's weighted sum, in [`FOLDED`] lanes.
type Folded = [Real; FOLDED];

/// What a planning step asks of its rollouts ([`Mppi::plan`]'s `roll_out`).
#[derive(Debug, Clone, Copy)]
enum Pass {
    /// The first n pinned plans (the mean and the warm start's candidates), without
    /// noise or the control-cost term: their costs into `costs[..n]`.
    Candidates(usize),
    /// An iteration's samples, drawn, rolled out, scored and weighed.
    Samples(u64),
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
    /// without candidates), and how many of them the current step scores; with
    /// `sample_null_action` one row more, the null plan's, after the scored ones.
    pinned: Vec<Real>,
    pinned_count: usize,
    /// The zero plan clamped to the bounds (H × m) with `sample_null_action`, else empty.
    null_plan: Vec<Real>,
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
        let scratch_per_block = scratch_per_block(&config, n, m);
        let padded = lane_blocks * LANES;
        let half_window = config.smoothing.window / 2;
        let smoother = config
            .smoothing
            .enabled
            .then(|| SavitzkyGolay::new(config.smoothing.window, config.smoothing.order));
        let mut null_plan = vec![0.0; if config.sample_null_action { hm } else { 0 }];
        bounds.clamp(&mut null_plan);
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
            null_plan,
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
        let null_rows = usize::from(!self.null_plan.is_empty());
        let pinned = match candidates {
            0 => Vec::new(),
            c => vec![0.0; (1 + c + null_rows) * self.mean.len()],
        };
        Mppi {
            pinned,
            pinned_count: 0,
            null_plan: self.null_plan,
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

    /// Replaces the plan U* (H × m row-major, clamped to the bounds): the plan the
    /// next step's warm start proposes from (pytorch_mppi's settable `U`). A plan of
    /// another length or with a non-finite entry is refused, and the plan kept.
    pub fn set_plan(&mut self, plan: &[Real]) -> Result<(), ConfigError> {
        let hm = self.solution.plan.len();
        if plan.len() != hm {
            return Err(ConfigError::DimensionMismatch {
                field: "plan".into(),
                expected: hm,
                found: plan.len(),
            });
        }
        if let Some(i) = plan.iter().position(|x| !x.is_finite()) {
            return Err(ConfigError::Invalid {
                field: format!("plan[{i}]"),
                reason: format!("{} is not finite", plan[i]),
            });
        }
        self.solution.plan.copy_from_slice(plan);
        self.bounds.clamp(&mut self.solution.plan);
        Ok(())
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
        let first = k / LANES * per_block + 2 * n;
        let record = &self.rollout_states[first..first + self.config.horizon * n];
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
    /// pinned plans, and with `sample_null_action` every iteration's next one is the null
    /// plan.
    fn rollout(&self, iteration: u64) -> Rollout<'_, D, C> {
        let null_rows = usize::from(!self.null_plan.is_empty());
        let pinned = match (iteration, self.pinned_count) {
            (0, rows) if rows > 0 => &self.pinned[..(rows + null_rows) * self.mean.len()],
            _ => &self.null_plan[..],
        };
        Rollout {
            dynamics: &self.dynamics,
            cost: &self.cost,
            bounds: &self.bounds,
            sigma: &self.config.noise_sigma,
            inverse_variance: &self.inverse_variance,
            control_cost: self
                .config
                .control_cost
                .then_some((self.config.temperature, self.config.noise_abs_cost)),
            mean: &self.mean,
            pinned,
            state: &self.state,
            mean_samples: self.mean_samples,
            seed: self.seed,
            step: self.step,
            iteration,
            control_dim: self.control_dim,
            together: match self.config.record_rollouts {
                true => 1,
                false => self
                    .dynamics
                    .blocks_together()
                    .clamp(1, MAX_BLOCKS_TOGETHER),
            },
        }
    }

    /// Writes the warm start's mean and candidates, clamped, into the pinned rows (a
    /// candidate that is not finite repeats the mean's row and is rejected: it is never
    /// a sample, since a NaN would reach the plan through a zero weight, nor chosen, and
    /// it is counted), and with `sample_null_action` the null plan after them; returns
    /// how many rows are scored and which are rejected, or `None` when the warm start has
    /// no candidates or offers none this step (the mean is then used as proposed).
    fn pin_candidates(&mut self) -> Option<(usize, [bool; crate::MAX_CANDIDATES + 1])> {
        let hm = self.mean.len();
        self.pinned_count = 0;
        self.solution.rejected_candidates = 0;
        if self.pinned.is_empty() {
            return None;
        }
        let offered = self.warm_start.candidates();
        let null_rows = usize::from(!self.null_plan.is_empty());
        let capacity = self.pinned.len() / hm - 1 - null_rows;
        assert!(
            offered.len().is_multiple_of(hm) && offered.len() / hm <= capacity,
            "the warm start offered {} values: candidates must be whole plans of H × m = {hm}, \
             at most its max_candidates() = {capacity}",
            offered.len()
        );
        if offered.is_empty() {
            return None;
        }
        let rows = 1 + offered.len() / hm;
        self.pinned[..hm].copy_from_slice(&self.mean);
        self.bounds.clamp(&mut self.pinned[..hm]);
        let mut rejected = [false; crate::MAX_CANDIDATES + 1];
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
        if null_rows > 0 {
            self.pinned[rows * hm..(rows + 1) * hm].copy_from_slice(&self.null_plan);
        }
        self.pinned_count = rows;
        Some((rows, rejected))
    }

    /// Rolls the first `rows` pinned plans out without noise, in one lane block
    /// (`Candidates`), and writes their costs into `costs[..rows]`. The plans are compared
    /// on their cost alone, without the control-cost term (which depends on their offset
    /// from the mean).
    fn score_candidates(&mut self, rows: usize) {
        let hm = self.mean.len();
        // One block of samples holds them all; its buffers are free until the rollouts.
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
        self.costs[..rows].copy_from_slice(&costs.0[..rows]);
    }

    /// Makes the cheapest of the `rows` scored pinned plans (their costs in
    /// `costs[..rows]`) the mean (ties and non-finite costs keep the earlier one, a
    /// rejected candidate is never chosen); returns its index.
    fn pick_candidate(&mut self, rows: usize, rejected: &[bool]) -> usize {
        let hm = self.mean.len();
        let costs = &self.costs[..rows];
        let mut best = 0;
        for (i, &c) in costs.iter().enumerate() {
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

    /// One planning step from `state`: the warm start's mean (or the cheapest candidate,
    /// scored by `roll_out`'s [`Pass::Candidates`]), then per iteration `roll_out`'s
    /// [`Pass::Samples`] (the samples drawn, rolled out and scored) and the weighted
    /// average. An error of `roll_out` ends the step and keeps the plan and the step
    /// counter as they were (so the next step draws the noise the failed one drew); the
    /// samples, costs and weights are the failed step's.
    fn plan<E>(
        &mut self,
        state: &[Real],
        mut roll_out: impl FnMut(&mut Self, Pass) -> Result<(), E>,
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
        self.solution.chosen_candidate = match self.pin_candidates() {
            None => 0,
            Some((rows, rejected)) => {
                roll_out(self, Pass::Candidates(rows)).map_err(PlanError::Problem)?;
                self.pick_candidate(rows, &rejected)
            }
        };
        self.backup.copy_from_slice(&self.solution.plan);
        self.solution.phases = PhaseTimes::default();
        (self.solution.pool_sections, self.solution.helped_sections) = (0, 0);
        for iteration in 0..self.config.iterations {
            if iteration > 0 {
                self.mean.copy_from_slice(&self.solution.plan);
            }
            let rolling = Instant::now();
            let rolled = roll_out(self, Pass::Samples(iteration as u64));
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
        let mut around_mean = vec![Lanes::ZERO; self.costs.len() / LANES];
        let mut rollout = self.rollout(self.config.iterations as u64 - 1);
        // The step counter has moved on to the next step.
        rollout.step = self.step.saturating_sub(1);
        // Once untimed, so the buffer's pages are mapped and the caches warm as in a step.
        self.simd.run(Draws {
            rollout: &rollout,
            samples: &mut samples,
            around_mean: &mut around_mean,
        });
        let started = Instant::now();
        self.simd.run(Draws {
            rollout: &rollout,
            samples: &mut samples,
            around_mean: &mut around_mean,
        });
        let elapsed = started.elapsed();
        std::hint::black_box(&samples);
        elapsed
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
        let native = |mppi: &mut Self, pass| {
            match pass {
                Pass::Candidates(rows) => mppi.score_candidates(rows),
                Pass::Samples(iteration) => mppi.roll_out(iteration),
            }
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
    fn a_plan_set_is_the_next_steps_proposal_clamped_and_a_bad_one_is_refused() {
        let config = MppiConfig {
            samples: 32,
            horizon: 4,
            warm_start: crate::WarmStartKind::Previous,
            ..Default::default()
        };
        let mut mppi = Mppi::new(
            config,
            crate::demo::Unicycle,
            crate::demo::RingDiscs::default(),
        )
        .unwrap();
        let hm = mppi.solution().plan.len();
        let plan: Vec<Real> = (0..hm).map(|i| i as Real - 3.0).collect();
        mppi.set_plan(&plan).unwrap();
        let mut clamped = plan.clone();
        mppi.bounds().clamp(&mut clamped);
        assert_eq!(mppi.solution().plan, clamped);
        assert!(mppi.set_plan(&plan[1..]).is_err());
        assert!(mppi.set_plan(&vec![Real::NAN; hm]).is_err());
        assert_eq!(
            mppi.solution().plan,
            clamped,
            "a refused plan leaves it as it was"
        );
        mppi.command(&crate::demo::START).unwrap();
        assert_eq!(
            mppi.mean(),
            &clamped[..],
            "the previous plan is the proposal"
        );
    }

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
