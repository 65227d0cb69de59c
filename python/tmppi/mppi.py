"""`MPPI`, the planner over your own model: pytorch_mppi's signature, numpy callbacks."""

from __future__ import annotations

import json
import warnings
from typing import Any

import numpy as np

from . import _tmppi
from ._arrays import _floats, _vector


def _vector_array(state: Any, n: int) -> np.ndarray:
    """`state` as a float32 vector of n entries (as `command` takes it)."""
    return np.frombuffer(_vector(state, n, "state"), dtype=np.float32).copy()
from .trace import TraceError, trace_model

__all__ = ["MPPI"]


class _Callbacks:
    """What the Rust planner calls to roll out all K samples one horizon step at a time:
    the user's functions, with their results checked and named."""

    def __init__(self, dynamics, running_cost, terminal_state_cost, step_dependent, k, n, m):
        self.dynamics, self.running_cost = dynamics, running_cost
        self.terminal_state_cost = terminal_state_cost
        self.step_dependent = step_dependent
        self.k, self.n, self.m = k, n, m

    def _result(self, value, shape, name):
        a = np.asarray(value)
        if a.dtype.kind not in "fiub":
            raise TypeError(f"{name} returned {a.dtype} values; it must return numbers")
        if a.shape != shape:
            raise ValueError(f"{name} returned shape {a.shape}; it must return {shape}")
        return np.ascontiguousarray(a, dtype=np.float32).tobytes()

    def _inputs(self, x, u):
        x = np.frombuffer(x, dtype=np.float32).reshape(self.k, self.n)
        return x, np.frombuffer(u, dtype=np.float32).reshape(self.k, self.m)

    def step(self, t, x, u):
        x, u = self._inputs(x, u)
        nxt = self.dynamics(x, u, t) if self.step_dependent else self.dynamics(x, u)
        return self._result(nxt, (self.k, self.n), "dynamics")

    def stage_costs(self, t, x, u):
        x, u = self._inputs(x, u)
        c = self.running_cost(x, u, t) if self.step_dependent else self.running_cost(x, u)
        return self._result(c, (self.k,), "running_cost")

    def terminal_costs(self, x):
        if self.terminal_state_cost is None:
            return None
        x = np.frombuffer(x, dtype=np.float32).reshape(self.k, self.n)
        return self._result(self.terminal_state_cost(x), (self.k,), "terminal_state_cost")


class MPPI:
    """MPPI over your own model, with pytorch_mppi's signature and numpy instead of torch.

    `dynamics(x, u) -> next` and `running_cost(x, u) -> cost` are batched: x is (K, nx),
    u is (K, m), float32 (read-only); next is (K, nx), cost (K,) of the state reached.
    With `step_dependent_dynamics=True` both also receive the horizon step t.
    `terminal_state_cost(x) -> (K,)` sees the last states. A single bound is mirrored as
    pytorch_mppi mirrors it (`u_max` alone: [-u_max, u_max]). `noise_sigma` is the noise
    **covariance** (m, m), as in pytorch_mppi; it must be diagonal (tmppi draws
    independent noise per control). `lambda_` is the temperature. As pytorch_mppi does,
    `command` shifts the plan by one step first (appending `u_init`, zeros by default)
    and adds the control cost lambda * U^T Sigma^-1 eps to every sample.

    `compile` says how the model runs. With `"auto"` (the default) the functions are
    traced once, with symbolic arrays in place of x and u, into programs that the
    planner's lane kernels run in Rust with the GIL released, as fast as a model written
    in Rust would nearly be; a model the tracer cannot follow (Python branching on a
    value, a function it does not know) falls back to the callbacks, with one warning
    saying why. `True` raises `tmppi.TraceError` instead; `False` always calls back.
    `compiled` says which path runs.

    The sampling, weights and mean run in Rust (the same noise streams as the built-in
    planner: a model equal to a built-in one gives its plan); the callbacks run on the
    calling thread, two calls per horizon step. An exception in a callback propagates;
    the plan stays as it was, and the next command plans that step again.
    """

    def __init__(
        self,
        dynamics,
        running_cost,
        nx: int,
        noise_sigma,
        num_samples: int = 100,
        horizon: int = 15,
        lambda_: float = 1.0,
        u_min=None,
        u_max=None,
        u_init=None,
        terminal_state_cost=None,
        step_dependent_dynamics: bool = False,
        seed: int = 0,
        compile: bool | str = "auto",
        u_per_command: int = 1,
        **config: Any,
    ) -> None:
        if int(u_per_command) < 1:
            raise ValueError(f"u_per_command must be at least 1, not {u_per_command}")
        if compile not in ("auto", True, False):
            raise ValueError(f"compile must be 'auto', True or False, not {compile!r}")
        cov = np.atleast_2d(np.asarray(noise_sigma, dtype=np.float64))
        m = cov.shape[0]
        if cov.shape != (m, m):
            raise ValueError(f"noise_sigma must be a square covariance, not shape {cov.shape}")
        if np.any(cov != np.diag(np.diag(cov))):
            raise ValueError("noise_sigma must be diagonal: tmppi draws independent noise per control")
        if np.any(~np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            raise ValueError(f"noise_sigma's diagonal must be positive and finite, not {np.diag(cov)}")

        def bound(b, fill, name):
            if b is None:
                return [fill] * m
            b = np.broadcast_to(np.asarray(b, dtype=np.float64), (m,))
            if np.any(np.isnan(b)):
                raise ValueError(f"{name} has NaN: {b}")
            return [float(v) for v in b]

        # pytorch_mppi mirrors a single-sided bound: u_max alone means [-u_max, u_max].
        if u_min is None and u_max is not None:
            u_min = -np.asarray(u_max, dtype=np.float64)
        elif u_max is None and u_min is not None:
            u_max = -np.asarray(u_min, dtype=np.float64)
        lower, upper = bound(u_min, -np.inf, "u_min"), bound(u_max, np.inf, "u_max")
        settings = {
            "samples": int(num_samples),
            "horizon": int(horizon),
            "temperature": float(lambda_),
            "noise_sigma": [float(s) for s in np.sqrt(np.diag(cov))],
            "exploration": 0.0,
            "warm_start": "shift",
            "control_cost": True,
            "threads": 1,
        }
        # pytorch_mppi's default: zeros appended when the plan shifts.
        u_init = np.zeros(m) if u_init is None else u_init
        settings["u_init"] = [float(v) for v in np.broadcast_to(np.asarray(u_init, np.float64), (m,))]
        settings.update(config)
        self._model = (dynamics, running_cost, terminal_state_cost, step_dependent_dynamics)
        self._bounds, self._compile = (lower, upper), compile
        self.nx, self.nu = int(nx), m
        self.u_per_command = int(u_per_command)
        self.seed = seed
        self._build(settings)

    def _build(self, settings: dict[str, Any]) -> None:
        """The planner of these settings: the model traced (or called back), reset."""
        dynamics, running_cost, terminal_state_cost, step_dependent = self._model
        compile, (lower, upper) = self._compile, self._bounds
        model = None
        if compile is not False:
            try:
                model = json.dumps(trace_model(dynamics, running_cost, terminal_state_cost,
                                               self.nx, self.nu, int(settings["samples"]),
                                               step_dependent))
            except TraceError as e:
                if compile is True:
                    raise
                warnings.warn(f"{e}; tmppi.MPPI calls the model back instead (compile=False "
                              "says so without this warning)", RuntimeWarning, stacklevel=3)
        try:
            self.core = _tmppi.ModelPlanner(json.dumps(settings), self.nx, lower, upper, model)
        except ValueError as e:
            if model is None or "the traced" not in str(e) or compile is True:
                raise
            warnings.warn(f"{e}; tmppi.MPPI calls the model back instead", RuntimeWarning,
                          stacklevel=3)
            self.core = _tmppi.ModelPlanner(json.dumps(settings), self.nx, lower, upper)
        self.config = json.loads(self.core.config)
        self._compiled = self.core.compiled
        self.K, self.T = self.config["samples"], self.config["horizon"]
        self._callbacks = _Callbacks(dynamics, running_cost, terminal_state_cost,
                                     step_dependent, self.K, self.nx, self.nu)
        self.core.reset(self.seed)

    def change_horizon(self, horizon: int) -> None:
        """Plans over `horizon` steps from now on, as pytorch_mppi's `change_horizon`: the
        plan is cut, or extended with `u_init`; the noise streams start again from the
        seed."""
        plan = self.U
        self._build(dict(self.config, horizon=int(horizon)))
        fill = np.asarray(self.config["u_init"], dtype=np.float32)
        rows = [plan[t] if t < len(plan) else fill for t in range(self.T)]
        self.U = np.stack(rows)

    def get_rollouts(self, state, num_rollouts: int = 1) -> np.ndarray:
        """The states (num_rollouts, T + 1, nx) the plan reaches from `state`, the first
        being `state`, as pytorch_mppi's `get_rollouts` (the model's own numpy function,
        called on real arrays: a deterministic model gives the same rollout each time)."""
        dynamics, _, _, step_dependent = self._model
        x = np.repeat(_vector_array(state, self.nx)[None], int(num_rollouts), axis=0)
        states = [x]
        for t, u in enumerate(self.U):
            us = np.repeat(u[None], len(x), axis=0)
            x = np.asarray(dynamics(x, us, t) if step_dependent else dynamics(x, us),
                           dtype=np.float32)
            states.append(x)
        return np.stack(states, axis=1)

    @property
    def compiled(self) -> bool:
        """Whether the traced programs run (else the callbacks)."""
        return self._compiled

    def command(self, state) -> np.ndarray:
        """Shifts the plan, plans from `state` (nx,) and returns the first control (m,),
        or with `u_per_command` = n > 1 the plan's first n, (n, m)."""
        state = _vector(state, self.nx, "state")
        u = self.core.command(state) if self._compiled else self.core.command(state, self._callbacks)
        if not self.core.planned:
            warnings.warn("tmppi.MPPI: every rollout's cost was NaN or infinite, so the plan was "
                          "kept as it was (solution['status'] is 'nofinitecost')", RuntimeWarning,
                          stacklevel=2)
        if self.u_per_command > 1:
            return self.U[: self.u_per_command].copy()
        return np.frombuffer(bytearray(u), dtype=np.float32)

    def reset(self, seed: int | None = None) -> None:
        """Forgets the plan (zeros) and reseeds the noise (the same seed without one)."""
        self.seed = self.seed if seed is None else seed
        self.core.reset(self.seed)

    @property
    def U(self) -> np.ndarray:
        """The current plan, (T, m); settable, as in pytorch_mppi: the next command shifts
        and refines the plan set (clamped to the bounds)."""
        return _floats(self.core.plan(), (self.T, self.nu))

    @U.setter
    def U(self, plan: Any) -> None:
        p = np.asarray(plan, dtype=np.float32)
        if p.shape != (self.T, self.nu):
            raise ValueError(f"U must have shape ({self.T}, {self.nu}), not {p.shape}")
        self.core.set_plan(np.ascontiguousarray(p).tobytes())

    @property
    def cost_total(self) -> np.ndarray:
        """The last step's sample costs, (K,)."""
        return _floats(self.core.costs(), (self.K,))

    @property
    def omega(self) -> np.ndarray:
        """The last step's sample weights, (K,)."""
        return _floats(self.core.weights(), (self.K,))

    @property
    def perturbed_action(self) -> np.ndarray:
        """The last step's clamped samples, (K, T, m)."""
        return _floats(self.core.samples(), (self.K, self.T, self.nu))

    @property
    def solution(self) -> dict[str, Any]:
        """The last step: plan (T, m), status, min and mean cost, ESS, finite samples and
        the planning time (ms, the callbacks' included)."""
        s = self.core.solution()
        s["plan"] = _floats(s["plan"], (-1, s["control_dim"]))
        return s
