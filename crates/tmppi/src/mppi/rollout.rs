//! The lane kernels of a planning step: a block of [`LANES`] samples drawn (counter-based
//! noise around the mean, clamped), rolled out through the dynamics and scored, in
//! code compiled for the vector unit, and the parallel work items that carry them.

use super::reduce::{Shares, Weigh};
#[cfg(doc)]
use crate::Mppi;
use crate::noise::{fill_normal_lanes, stream_key};
use crate::num::{Mask, Num, each};
use crate::simd::{Dispatch, Kernel};
use crate::threads::Parts;
use crate::{ControlBounds, Cost, Dynamics, Flags, LANES, Lanes, MAX_BLOCKS_TOGETHER, Real};

/// Everything one sample's rollout reads, shared by the parallel workers.
pub(super) struct Rollout<'a, D, C> {
    pub(super) dynamics: &'a D,
    pub(super) cost: &'a C,
    pub(super) bounds: &'a ControlBounds,
    pub(super) sigma: &'a [Real],
    pub(super) inverse_variance: &'a [Real],
    /// λ, when the control-cost term is on, and whether it takes |ε| (`noise_abs_cost`).
    pub(super) control_cost: Option<(Real, bool)>,
    pub(super) mean: &'a [Real],
    /// Plans (H × m each) that replace the first samples, without noise.
    pub(super) pinned: &'a [Real],
    pub(super) state: &'a [Real],
    pub(super) mean_samples: usize,
    pub(super) seed: u64,
    pub(super) step: u64,
    pub(super) iteration: u64,
    pub(super) control_dim: usize,
    /// Blocks stepped side by side ([`Dynamics::blocks_together`]; 1 while rollouts
    /// are recorded).
    pub(super) together: usize,
}

impl<D, C> Rollout<'_, D, C> {
    /// Draws the block of samples `first ..= first + LANES − 1` into `v` (clamped, the
    /// pinned plans in their rows); returns 1 for the lanes sampled around the mean and 0
    /// for the pure-noise ones.
    #[inline(always)]
    pub(super) fn draw(&self, first: usize, v: &mut [Lanes]) -> Lanes {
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
    pub(super) fn centre_and_clamp(&self, m: usize, around_mean: &Lanes, v: &mut [Lanes]) {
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
    /// V − centre; |ε| with `noise_abs_cost`) of the block `v` to `total`, if it is on.
    #[inline(always)]
    pub(super) fn add_control_cost(&self, v: &[Lanes], around_mean: &Lanes, total: &mut Lanes) {
        let Some((lambda, abs)) = self.control_cost else {
            return;
        };
        let m = self.control_dim;
        let mut term = Lanes::ZERO;
        for (u_t, mean_t) in v.chunks_exact(m).zip(self.mean.chunks_exact(m)) {
            for i in 0..m {
                let scale = mean_t[i] * self.inverse_variance[i];
                for l in 0..LANES {
                    let noise = u_t[i][l] - around_mean[l] * mean_t[i];
                    term[l] = scale.mul_add(if abs { noise.abs() } else { noise }, term[l]);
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
    pub(super) fn block(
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
    pub(super) fn roll(
        &self,
        v: &[Lanes],
        around_mean: &Lanes,
        scratch: &mut [Lanes],
    ) -> (Lanes, [bool; LANES]) {
        let m = self.control_dim;
        let n = self.state.len();
        // [current n][next n][the recorded states (H n), or none][m, unused here]
        let (pair, rest) = scratch.split_at_mut(2 * n);
        let recorded = rest.len() - m;
        let record = &mut rest[..recorded];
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

    /// [`Rollout::roll`] on blocks side by side (`v` holds their H × m lane vectors one
    /// after the other, `around_mean` one per block) through [`Dynamics::step_blocks`]
    /// and [`Cost::stage_blocks`], the same bits block by block; their costs and
    /// collision flags go to `costs` and `collided`. `scratch` is the blocks' rollout
    /// scratch, used as [current states][next states][controls at step t].
    #[inline(always)]
    fn roll_together(
        &self,
        v: &[Lanes],
        around_mean: &[Lanes],
        scratch: &mut [Lanes],
        costs: &mut [Real],
        collided: &mut [bool],
    ) {
        let (m, n, blocks) = (self.control_dim, self.state.len(), around_mean.len());
        let hm = v.len() / blocks;
        let (mut current, rest) = scratch.split_at_mut(blocks * n);
        let (mut next, rest) = rest.split_at_mut(blocks * n);
        let controls = &mut rest[..blocks * m];
        for (lanes, &x) in current.iter_mut().zip(self.state.iter().cycle()) {
            *lanes = Lanes::splat(x);
        }
        let mut total = [Lanes::ZERO; MAX_BLOCKS_TOGETHER];
        let mut hit = [Mask::splat(false); MAX_BLOCKS_TOGETHER];
        let (total, hit) = (&mut total[..blocks], &mut hit[..blocks]);
        for t in 0..hm / m {
            for (u, block) in controls.chunks_exact_mut(m).zip(v.chunks_exact(hm)) {
                u.copy_from_slice(&block[t * m..(t + 1) * m]);
            }
            self.dynamics.step_blocks(current, controls, t, next);
            self.cost.stage_blocks(next, controls, t, total, hit);
            std::mem::swap(&mut current, &mut next);
        }
        let mut terminal = [Lanes::ZERO; MAX_BLOCKS_TOGETHER];
        self.cost.terminal_blocks(current, &mut terminal[..blocks]);
        for (b, block) in v.chunks_exact(hm).enumerate() {
            total[b] += terminal[b];
            self.add_control_cost(block, &around_mean[b], &mut total[b]);
            costs[b * LANES..(b + 1) * LANES].copy_from_slice(&total[b].0);
            collided[b * LANES..(b + 1) * LANES].copy_from_slice(&hit[b].to_bools());
        }
    }
}

/// The warm start's candidates (`Mppi::score_candidates`), rolled out in one lane
/// block without noise: lane l holds pinned row l, the lanes past the `rows` rows repeat
/// the last (their costs are not read). Nothing is drawn, since every lane read is a
/// pinned row, and the control-cost term is off here, so no lane is "around the mean".
pub(super) struct Candidates<'a, 'r, D, C> {
    pub(super) rollout: &'a Rollout<'r, D, C>,
    pub(super) rows: usize,
    /// H × m lane vectors.
    pub(super) samples: &'a mut [Lanes],
    pub(super) states: &'a mut [Lanes],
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
pub(super) struct Blocks<'a, 'r, D, C> {
    pub(super) rollout: &'a Rollout<'r, D, C>,
    /// The index of the first block.
    pub(super) first: usize,
    pub(super) per_block: usize,
    pub(super) samples: &'a mut [Lanes],
    pub(super) costs: &'a mut [Real],
    pub(super) collided: &'a mut [bool],
    pub(super) states: &'a mut [Lanes],
}

impl<D: Dynamics, C: Cost> Kernel for &mut Blocks<'_, '_, D, C> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let hm = self.rollout.mean.len();
        let together = self.rollout.together;
        if together > 1 {
            let mut around_mean = [Lanes::ZERO; MAX_BLOCKS_TOGETHER];
            for (g, (((v, costs), hits), scratch)) in self
                .samples
                .chunks_mut(together * hm)
                .zip(self.costs.chunks_mut(together * LANES))
                .zip(self.collided.chunks_mut(together * LANES))
                .zip(self.states.chunks_mut(together * self.per_block))
                .enumerate()
            {
                let first = self.first + g * together;
                for (b, block) in v.chunks_exact_mut(hm).enumerate() {
                    around_mean[b] = self.rollout.draw((first + b) * LANES, block);
                }
                let blocks = v.len() / hm;
                self.rollout
                    .roll_together(v, &around_mean[..blocks], scratch, costs, hits);
            }
            return;
        }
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
    pub(super) fn split_at(self, count: usize) -> (Self, Self) {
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

/// [`Blocks`] and their [`Shares`] as parallel work items of at most `per_chunk` blocks.
pub(super) struct Chunks<'a, 'r, D, C> {
    pub(super) blocks: Blocks<'a, 'r, D, C>,
    pub(super) shares: Shares<'a>,
    pub(super) per_chunk: usize,
}

impl<D: Dynamics, C: Cost> Chunks<'_, '_, D, C> {
    /// Draws, rolls out and scores the blocks, then weighs them (their samples in this
    /// core's cache, if not in its L1), each in code compiled for `simd`'s vector unit.
    pub(super) fn run(mut self, simd: Dispatch) {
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

/// Every block of samples drawn (a kernel): `samples` gets them, `around_mean` each
/// block's lanes sampled around the mean ([`Rollout::draw`]).
pub(super) struct Draws<'a, 'r, D, C> {
    pub(super) rollout: &'a Rollout<'r, D, C>,
    pub(super) samples: &'a mut [Lanes],
    pub(super) around_mean: &'a mut [Lanes],
}

impl<D, C> Kernel for Draws<'_, '_, D, C> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let hm = self.rollout.mean.len();
        let blocks = self
            .samples
            .chunks_exact_mut(hm)
            .zip(self.around_mean.iter_mut());
        for (b, (v, around_mean)) in blocks.enumerate() {
            *around_mean = self.rollout.draw(b * LANES, v);
        }
    }
}

/// The control-cost term of every block of drawn samples added to their costs (a
/// kernel; [`Rollout::add_control_cost`]).
pub(super) struct ControlCosts<'a, 'r, D, C> {
    pub(super) rollout: &'a Rollout<'r, D, C>,
    pub(super) samples: &'a [Lanes],
    pub(super) around_mean: &'a [Lanes],
    pub(super) costs: &'a mut [Real],
}

impl<D, C> Kernel for ControlCosts<'_, '_, D, C> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let hm = self.rollout.mean.len();
        let blocks = self.samples.chunks_exact(hm).zip(self.around_mean);
        for ((v, around_mean), costs) in blocks.zip(self.costs.chunks_exact_mut(LANES)) {
            let mut term = Lanes::ZERO;
            self.rollout.add_control_cost(v, around_mean, &mut term);
            for (total, term) in costs.iter_mut().zip(term.0) {
                *total += term;
            }
        }
    }
}
