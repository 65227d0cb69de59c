//! # tmppi: model predictive path integral control
//!
//! One MPPI planning step from state x₀ with K samples, horizon H, temperature λ and
//! per-dimension noise σ:
//!
//! 1. take the mean control sequence U (H × m) from a [`WarmStart`];
//! 2. draw ε_k ~ N(0, diag σ²); the first ⌊(1 − ρ)K⌋ samples are V_k = U + ε_k, the
//!    other ρK are pure noise V_k = ε_k; every V_k is clamped to the control bounds;
//! 3. roll each out, x_{t+1} = f(x_t, V_{k,t}), with cost
//!    S_k = Σ_t c(x_{t+1}, V_{k,t}, t) + φ(x_H) (optionally + λ Σ_t U_tᵀ Σ⁻¹ ε_t);
//! 4. weight w_k = exp(−(S_k − min S)/λ) / Σ_j exp(−(S_j − min S)/λ) (non-finite costs
//!    get zero weight; if none is finite, the previous plan is kept);
//! 5. U* = Σ_k w_k V_k, optionally Savitzky–Golay smoothed; apply U*₀.
//!
//! The main types: [`Dynamics`] and [`Cost`] describe the problem, [`MppiConfig`] the
//! planner (its `Default` is the study's setting), [`Mppi`] plans and implements
//! [`Controller`], and [`Solution`] reports the plan with its diagnostics (status,
//! min/mean cost, effective sample size, collision share, planning time).
//!
//! The planning step allocates nothing, runs the samples in parallel (on the planner's
//! own threads or the rayon pool it is called on), and gives bit-identical plans for a
//! seed whatever the thread count: each
//! sample draws from its own counter-based stream keyed by (seed, step, iteration,
//! sample), and every reduction runs in a fixed order.
//!
//! A problem's [`Dynamics::step`] and [`Cost::stage`] are written once, generically over
//! the number type [`Num`] ([`num`]): the same code steps one sample (`R = Real`) and
//! [`LANES`] = 16 samples at once (`R = Lanes`, in structure-of-arrays layout), which the
//! compiler turns into SIMD instructions for the widest vector unit the CPU has (chosen
//! at run time, [`VectorUnit`]); the two agree bit for bit by construction, and the
//! planner adds up the stages. Build with `--release`: a debug build keeps the lane
//! loops scalar and unrolled, and is orders of magnitude slower.
//!
//! ```
//! use tmppi::{ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, Num, Stage};
//!
//! /// A point on a line: x' = x + u·dt, |u| ≤ 1.
//! struct Line;
//! impl Dynamics for Line {
//!     fn state_dim(&self) -> usize { 1 }
//!     fn control_dim(&self) -> usize { 1 }
//!     fn control_bounds(&self) -> ControlBounds { ControlBounds::new(&[(-1.0, 1.0)]) }
//!     fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
//!         next[0] = x[0] + u[0] * 0.1;
//!     }
//! }
//! /// Reach x = 1.
//! struct Target;
//! impl Cost for Target {
//!     fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
//!         Stage::new((x[0] - 1.0).square())
//!     }
//! }
//!
//! let config = MppiConfig { samples: 200, horizon: 10, noise_sigma: vec![0.5], ..Default::default() };
//! let mut mppi = Mppi::new(config, Line, Target)?;
//! mppi.reset(42);
//! let mut x = [0.0];
//! for _ in 0..40 {
//!     let u = mppi.command(&x)?[0];
//!     x[0] += 0.1 * u;
//! }
//! assert!((x[0] - 1.0).abs() < 0.1);
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! ```

/// The README's Rust code, compiled and run as a doctest.
#[cfg(doctest)]
#[doc = include_str!("../../../README.md")]
struct ReadmeDoctests;

mod config;
pub mod demo;
pub mod fastmath;
mod mppi;
pub mod noise;
pub mod num;
mod problem;
pub mod program;
pub mod simd;
pub mod smoothing;
mod threads;
mod warm_start;
pub mod weights;

pub use config::{ConfigError, MppiConfig, SmoothingConfig, WarmStartKind};
pub use mppi::{
    BatchMppi, BatchProblem, Controller, MemoryShortfall, Mppi, PhaseTimes, PlanError, Solution,
    StateError, Status, available_memory, memory_shortfall, planning_memory,
};
pub use num::{Flags, LANES, Lanes, Mask, Num, Stage};
pub use problem::{ControlBounds, Cost, Dynamics, LaneMismatch, MAX_BLOCKS_TOGETHER, check_lanes};
pub use simd::VectorUnit;
pub use warm_start::{
    MAX_CANDIDATES, Previous, PreviousOrShift, Shift, ShiftFill, WarmStart, Zero,
};

/// The floating-point type of states, controls and costs.
pub type Real = f32;
