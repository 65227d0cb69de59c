//! The vector unit the rollouts run on, chosen at run time: one binary, built without any
//! `target-cpu` flag, uses AVX-512 or AVX2 where the CPU has them.
//!
//! The planner's lane loops are plain Rust over [`crate::LANES`] values; compiled inside
//! a function with wider vector features enabled (pulp's `vectorize`, which holds the
//! one `unsafe` call after checking the CPU), the same loops become wider instructions.
//! The arithmetic is the same IEEE operations in every path (Rust never contracts a·b + c
//! into an FMA on its own; the fused multiply-adds are written out, [`crate::Num::mul_add`],
//! one instruction on AVX2 and AVX-512 and libm's correctly rounded `fmaf` on the SSE2
//! baseline; the fast-math functions are exact or branch-free), so the plans are bit for
//! bit the same whichever unit runs them; a test pins it. The price is the baseline's
//! speed: a libm call per multiply-add, which keeps its lane loops scalar (several
//! times slower than the same loops without fused multiply-adds, slower still where
//! the call computes in software).

use serde::{Deserialize, Serialize};

/// The widest vector instructions the rollouts may use. The planner uses the narrower of
/// this and what the CPU has (x86-64 only; other targets use their baseline, which is
/// NEON on aarch64).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VectorUnit {
    /// The target's baseline (SSE2 on x86-64).
    Baseline,
    /// AVX2 and FMA (x86-64-v3).
    Avx2,
    /// AVX-512 F/BW/CD/DQ/VL (x86-64-v4); the default, meaning "the widest there is".
    #[default]
    Avx512,
}

impl VectorUnit {
    /// Whether this is the default (for `skip_serializing_if`).
    pub(crate) fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The name in configs and reports: `baseline`, `avx2` or `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Baseline => "baseline",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }

    /// Every unit, widest first.
    pub const ALL: [Self; 3] = [Self::Avx512, Self::Avx2, Self::Baseline];

    /// The unit this CPU gives the planner under the cap `self`.
    pub fn available(self) -> Self {
        Dispatch::new(self).unit()
    }

    /// A warning for the user where this CPU leaves the planner the slow baseline: on
    /// x86-64 without AVX2 and FMA, where every multiply-add is a libm call. `None`
    /// elsewhere (aarch64's baseline, NEON, has the fused multiply-add).
    pub fn slow_baseline_warning() -> Option<&'static str> {
        (cfg!(target_arch = "x86_64") && Self::default().available() == Self::Baseline).then_some(
            "this CPU has no AVX2 and FMA, so the planner runs on the SSE2 baseline: the same \
             plans, many times slower than on AVX2 (docs/performance.md)",
        )
    }
}

/// Its name ([`VectorUnit::name`]): `avx512`, `avx2` or `baseline`.
impl std::fmt::Display for VectorUnit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for VectorUnit {
    type Err = String;
    /// `avx512`, `avx2` or `baseline` ([`VectorUnit::name`]).
    fn from_str(text: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|u| u.name() == text)
            .ok_or_else(|| format!("expected avx512, avx2 or baseline, got {text:?}"))
    }
}

/// A vector unit the CPU was checked to have: runs a [`Kernel`] compiled for it. The
/// planner holds one; other hot loops (the learned warm start's inference in
/// `tmppi-learn`) use it the same way.
///
/// ```
/// use tmppi::simd::{Dispatch, Kernel};
/// use tmppi::VectorUnit;
/// struct Sum<'a>(&'a [f32]);
/// impl Kernel for Sum<'_> {
///     type Output = f32;
///     #[inline(always)]
///     fn run(self) -> f32 {
///         self.0.iter().sum()
///     }
/// }
/// let unit = Dispatch::new(VectorUnit::default());
/// assert_eq!(unit.run(Sum(&[1.0, 2.0, 3.0])), 6.0);
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Dispatch(Unit);

#[derive(Debug, Clone, Copy)]
enum Unit {
    #[cfg(target_arch = "x86_64")]
    Avx512(pulp::x86::V4),
    #[cfg(target_arch = "x86_64")]
    Avx2(pulp::x86::V3),
    Baseline,
}

impl Dispatch {
    /// The widest unit the CPU has, up to `cap` (two cached feature tests).
    pub fn new(cap: VectorUnit) -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if cap >= VectorUnit::Avx512
                && let Some(simd) = pulp::x86::V4::try_new()
            {
                return Self(Unit::Avx512(simd));
            }
            if cap >= VectorUnit::Avx2
                && let Some(simd) = pulp::x86::V3::try_new()
            {
                return Self(Unit::Avx2(simd));
            }
        }
        let _ = cap;
        Self(Unit::Baseline)
    }

    /// Which unit this is.
    pub fn unit(self) -> VectorUnit {
        match self.0 {
            #[cfg(target_arch = "x86_64")]
            Unit::Avx512(_) => VectorUnit::Avx512,
            #[cfg(target_arch = "x86_64")]
            Unit::Avx2(_) => VectorUnit::Avx2,
            Unit::Baseline => VectorUnit::Baseline,
        }
    }

    /// Runs `kernel` compiled for this unit.
    #[inline(always)]
    pub fn run<K: Kernel>(self, kernel: K) -> K::Output {
        match self.0 {
            #[cfg(target_arch = "x86_64")]
            Unit::Avx512(simd) => simd.vectorize(Compiled(kernel)),
            #[cfg(target_arch = "x86_64")]
            Unit::Avx2(simd) => simd.vectorize(Compiled(kernel)),
            Unit::Baseline => kernel.run(),
        }
    }
}

/// Work for [`Dispatch::run`]. Only code inlined into the dispatched function is compiled
/// for its vector unit, so `run` and everything it calls are `#[inline(always)]` (a
/// closure would not do: its body is a function of its own, which need not be inlined);
/// a problem's `step` and `stage` should be too.
pub trait Kernel {
    /// What the work returns.
    type Output;
    /// Does the work.
    fn run(self) -> Self::Output;
}

/// A kernel as pulp's work item.
struct Compiled<K>(K);

impl<K: Kernel> pulp::NullaryFnOnce for Compiled<K> {
    type Output = K::Output;
    #[inline(always)]
    fn call(self) -> K::Output {
        self.0.run()
    }
}
