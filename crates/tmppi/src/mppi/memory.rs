//! The bytes a planning step's buffers take, counted before they are allocated.

use super::FOLDED;
use crate::weights::BlockShare;
use crate::{ConfigError, LANES, MppiConfig, Real};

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
    let states = scratch_per_block(config, n, m) as u64;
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

/// Planning buffers that do not fit the machine's available memory
/// ([`memory_shortfall`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryShortfall {
    /// What the planners' buffers need (bytes; None: too large to count).
    pub need: Option<u64>,
    /// What the machine has available (bytes).
    pub available: u64,
    /// The largest K whose buffers would fit, the rest of the config the same (0: none).
    pub fits: usize,
}

/// Whether the buffers of `planners` planners of `config` (m controls, n states)
/// planning at once fit the machine's available memory: None if they do (or the
/// memory cannot be read), else what they need, what there is, and the largest K that
/// would fit.
pub fn memory_shortfall(
    config: &MppiConfig,
    m: usize,
    n: usize,
    planners: usize,
) -> Option<MemoryShortfall> {
    let need = |samples: usize| {
        let config = MppiConfig {
            samples,
            ..config.clone()
        };
        planning_memory(&config, m, n).and_then(|b| b.checked_mul(planners as u64))
    };
    let available = available_memory()?;
    let wanted = need(config.samples);
    if wanted.is_some_and(|b| b <= available) {
        return None;
    }
    // The largest K whose buffers fit (they grow with K).
    let (mut fits, mut over) = (0, config.samples);
    while over - fits > 1 {
        let mid = fits + (over - fits) / 2;
        if need(mid).is_some_and(|b| b <= available) {
            fits = mid;
        } else {
            over = mid;
        }
    }
    Some(MemoryShortfall {
        need: wanted,
        available,
        fits,
    })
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
/// the H reached states with recorded rollouts, and a control (blocks rolled out side
/// by side gather their controls at step t there).
pub(super) fn scratch_per_block(config: &MppiConfig, n: usize, m: usize) -> usize {
    2 * n
        + m
        + if config.record_rollouts {
            config.horizon * n
        } else {
            0
        }
}

/// Refuses planning buffers larger than the machine's available memory, with the
/// numbers, before anything is allocated.
pub(super) fn check_memory(config: &MppiConfig, m: usize, n: usize) -> Result<(), ConfigError> {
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
