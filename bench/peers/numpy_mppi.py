"""A vectorised numpy MPPI (float32): the same planning step as tmppi's.

One `command(state)` call is one planning step (algorithm.md):

1. noise ε ~ N(0, diag(σ²)), laid out (H, m, K) so each operation runs over K
   contiguous samples;
2. samples: the first ⌊(1 − ρ) K⌋ are U + ε, the rest are pure noise ε; all clamped
   to the control bounds;
3. rollout and stage costs (problems.numpy_rollout), S_k summed over the horizon;
4. weights w = softmax(−(S − min S) / λ), non-finite costs get zero weight;
5. update U* = Σ_k w_k V_k; the plan is kept as the next step's mean (tmppi's
   default warm start "previous") and U*[0] is returned.
"""

import numpy as np

from problems import F32, numpy_rollout


class NumpyMPPI:
    """MPPI for one exported task, with K samples and the task's horizon."""

    def __init__(self, task, samples, seed=0):
        self.task = task
        self.samples = samples
        # ⌊(1 − ρ) K⌋ as tmppi's MppiConfig::mean_samples: ρ comes from an f32 (0.2 is
        # 0.2000000030), so a relative slack of 1e-6 makes ρ = 0.2, K = 500 give 400.
        self.mean_samples = int(np.floor((1.0 - task.exploration) * samples * (1.0 + 1e-6)))
        h, m = task.horizon, task.control_dim
        # (H, m, 1) so that they broadcast over the samples.
        self.sigma = task.noise_sigma.reshape(1, m, 1)
        self.lower = task.lower.reshape(1, m, 1)
        self.upper = task.upper.reshape(1, m, 1)
        self.plan = task.mean.copy()
        self.rng = np.random.default_rng(seed)
        self.controls = np.empty((h, m, samples), dtype=F32)

    def command(self, state):
        """One planning step from `state`; returns the first control of the new plan."""
        task = self.task
        v = self.controls
        self.rng.standard_normal(out=v, dtype=F32)
        v *= self.sigma
        v[:, :, : self.mean_samples] += self.plan[:, :, None]
        np.clip(v, self.lower, self.upper, out=v)

        costs, _ = numpy_rollout(task, state, v)

        finite = np.isfinite(costs)
        if not finite.any():
            return self.plan[0]
        shifted = np.where(finite, costs - costs[finite].min(), F32(np.inf))
        w = np.exp(-shifted / F32(task.temperature))
        w /= w.sum()
        # Σ_k w_k V_k over the last axis: (H, m, K) · (K,) -> (H, m).
        self.plan = v @ w
        return self.plan[0]
