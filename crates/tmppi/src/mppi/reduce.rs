//! The reductions of a planning step: each block of samples weighed as it is rolled
//! out (its e_k, its share of the weighting, its weighted sum), and the plan's sum over
//! the blocks in a fixed order ([`crate::weights`]).

use super::{FOLDED, Folded};
use crate::simd::Kernel;
use crate::weights::{BlockShare, pairwise_sum, weigh_block};
use crate::{LANES, Lanes, MppiConfig, Real};

/// Lane blocks of samples weighed ([`Shares::weigh`]): `samples` holds their controls (H ×
/// m lane vectors each), `costs` their costs; the first is block `first`.
pub(super) struct Weigh<'a> {
    pub(super) first: usize,
    pub(super) samples: &'a [Lanes],
    pub(super) costs: &'a [Real],
    pub(super) shares: Shares<'a>,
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
pub(super) struct Shares<'a> {
    /// K: the lanes of later samples (the last block's padding) get no weight.
    pub(super) sample_count: usize,
    /// 1/λ.
    pub(super) inv_temperature: Real,
    /// H × m.
    pub(super) hm: usize,
    /// `LANES` per block.
    pub(super) exps: &'a mut [Real],
    /// One per block.
    pub(super) blocks: &'a mut [BlockShare],
    /// H × m per block.
    pub(super) sums: &'a mut [Folded],
}

impl<'a> Shares<'a> {
    /// Where the blocks of a step's K = `config.samples` samples (H × m = `hm` entries
    /// each) are weighed at `config.temperature`.
    pub(super) fn new(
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
    pub(super) fn weigh(&mut self, b: usize, first: usize, costs: &[Real; LANES], v: &[Lanes]) {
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
    pub(super) fn split_at(self, count: usize) -> (Self, Self) {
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

/// U* = Σ_b c_b Σ_{k∈b} e_k V_k: per entry and folded lane over the blocks in order
/// (into `sums`), then the lanes of each entry ([`pairwise_sum`]). A block of weight 0
/// is skipped: it would add exact zeros (the sums start at +0 and never become −0, so
/// adding ±0 changes no bit), and at racing's K = 10000 all but a few dozen of the 625
/// blocks weigh 0.
pub(super) struct PlanSum<'a> {
    pub(super) shares: &'a [BlockShare],
    pub(super) block_sums: &'a [Folded],
    /// H × m.
    pub(super) sums: &'a mut [Folded],
    pub(super) plan: &'a mut [Real],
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
