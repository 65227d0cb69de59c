"""`Planner`, MPPI over a built-in task (TransformerMPPI with a model), and
`run_episode`, a whole closed loop of one in Rust."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from . import _args, _tmppi
from ._arrays import _F32, _floats
from ._tmppi import methods
from .envs import Episode, _core
from .learn import Model

__all__ = ["Planner", "run_episode", "methods"]

# The learned methods by (model labels, proposal), from the one method table in Rust.
_LEARNED = {learned: name for name, learned, _ in _tmppi.method_table() if learned is not None}


class Planner:
    """MPPI over a built-in task; with `model`, TransformerMPPI.

    Settings left as None take the task's (the study's) values. `noise_std` is the
    standard deviation per control dimension. `method` is a name of `tmppi.methods()`
    (`MPPI`, `MPPI+shift`, ...); with a `model` it follows from the model's labels and
    `proposal` (`replace`, the study's, or `candidate`). Further MPPI settings
    (`iterations`, `smoothing`, `u_init`, ...) go in `**config`.
    """

    def __init__(
        self,
        env: Any,
        samples: int | None = None,
        horizon: int | None = None,
        temperature: float | None = None,
        noise_std: Any = None,
        exploration: float | None = None,
        warm_start: str | None = None,
        threads: int = 1,
        record_rollouts: bool = False,
        model: "Model | None" = None,
        proposal: str | None = None,
        method: str | None = None,
        **config: Any,
    ) -> None:
        changes = dict(config)
        for field, value in [
            ("samples", samples),
            ("horizon", horizon),
            ("temperature", temperature),
            ("exploration", exploration),
            ("warm_start", warm_start),
        ]:
            if value is not None:
                changes[field] = value
        changes["threads"] = threads
        changes["record_rollouts"] = record_rollouts
        # Each checked by the kind of its MppiConfig field and named by it.
        changes = _args.settings(changes)
        if noise_std is not None:
            changes["noise_sigma"] = _args.floats(noise_std, "noise_std", positive=True)
        proposal = _args.optional(_args.text, proposal, "proposal")
        method = _args.optional(_args.text, method, "method")
        if model is not None:
            learned = _LEARNED.get((model.labels, proposal or "replace"))
            if learned is None:
                raise ValueError(f"proposal {proposal!r}: it is 'replace' or 'candidate'")
            if method is not None and method != learned:
                raise ValueError(f"method {method!r} does not use a {model.labels} model")
            method = learned
        elif proposal is not None:
            raise ValueError("proposal needs a model")
        self.env_task = _core(env).name
        self.core = _tmppi.Planner(
            _core(env),
            method or "MPPI",
            _args.dumps(changes),
            None if model is None else model.core,
        )
        self.config = json.loads(self.core.config)
        self.method = self.core.method
        self._env = env
        self._env_core = _core(env)

    def reset(self, seed: int) -> None:
        """Forgets the plan and reseeds the noise (as `tmppi run --seed` does)."""
        self.core.reset(_args.seed(seed))

    def command(self, env: Any = None) -> np.ndarray:
        """Brings the cost to `env`'s instant, plans, and returns the control, (m,)."""
        core = self._env_core if env is None or env is self._env else _core(env)
        return np.frombuffer(self.core.command(core), _F32).copy()

    @property
    def solution(self) -> dict[str, Any]:
        """The last planning step: plan (H, m), status, min_cost, mean_cost, ess,
        collision_share, finite_samples, chosen_candidate, planning_ms, and
        pool_sections / helped_sections (the step's sections shared out on the
        planner's own pool, `threads` ≥ 2, and those a helper thread took part in)."""
        s = self.core.solution()
        s["plan"] = _floats(s["plan"], (-1, s["control_dim"]))
        return s

    @property
    def costs(self) -> np.ndarray:
        """The sample costs of the last iteration, (K,)."""
        return _floats(self.core.costs(), (-1,))

    @property
    def weights(self) -> np.ndarray:
        """The sample weights of the last iteration, (K,)."""
        return _floats(self.core.weights(), (-1,))

    def sampled_states(self) -> np.ndarray:
        """The states each sample reached, (K, H, n); needs record_rollouts=True."""
        states = self.core.sampled_states()
        if states is None:
            raise ValueError("make the planner with record_rollouts=True to keep the rollouts")
        k, h = self.config["samples"], self.config["horizon"]
        return _floats(states, (k, h, -1))


def run_episode(env: Any, planner: Planner, seed: int | None = None) -> Episode:
    """Runs an episode to its end, the whole closed loop in Rust (the GIL released).

    With `seed`, the env is reset to map `seed` and the planner's noise is seeded with
    it, as `tmppi run --seed` does; without, the episode goes on from where the env is
    (it must not have stepped) with the planner as it is. Ctrl-C stops it within 50 ms
    with `KeyboardInterrupt`; the env is left mid-episode (run it again with a seed)."""
    core = _core(env)
    if not isinstance(planner, Planner):
        raise TypeError(f"planner: expected a tmppi.Planner, got {type(planner).__name__}")
    if seed is not None:
        seed = _args.seed(seed)
        if hasattr(env, "reset") and env is not core:
            env.reset(seed=seed)
        else:
            core.reset(seed)
        planner.reset(seed)
    d = _tmppi.run_episode(core, planner.core)
    n, m = len(core.state_names), len(core.control_names)
    return Episode(
        termination=d["termination"],
        steps=d["steps"],
        cost=d["cost"],
        planning_ms=np.asarray(d["planning_ms"]),
        states=_floats(d["states"], (-1, n)),
        controls=_floats(d["controls"], (-1, m)),
    )
