"""`MPPI`, the planner over your own model: pytorch_mppi's signature, numpy callbacks."""

from __future__ import annotations

import json
import warnings
from collections.abc import MutableMapping
from typing import Any, Callable, Iterator

import numpy as np

from . import _args, _tmppi
from ._arrays import _floats, _vector
from ._params import keywords, parameter, parameter_values, takes_trajectory
from .trace import TraceError, trace_model

__all__ = ["MPPI"]

class _Model:
    """The user's functions as tmppi.MPPI calls them on real arrays (the callbacks and
    `get_rollouts`): with the step t (`step_dependent_dynamics`), the controls scaled by
    `u_scale`, the parameters each names as keyword arguments, and the terminal cost in
    its form (tmppi's `(x)` or pytorch_mppi's `(states, actions)`)."""

    def __init__(self, dynamics, running_cost, terminal_state_cost, step_dependent: bool,
                 u_scale: float, params: dict[str, np.ndarray]) -> None:
        self.dynamics_fn, self.running_cost_fn = dynamics, running_cost
        self.terminal_fn, self.step_dependent = terminal_state_cost, step_dependent
        self.u_scale, self.params = float(u_scale), params
        self.trajectory = terminal_state_cost is not None and takes_trajectory(
            terminal_state_cost, params)
        taken = 3 if step_dependent else 2
        self.uses = {
            "dynamics": keywords(dynamics, params, taken, "dynamics"),
            "stage": keywords(running_cost, params, taken, "running_cost"),
            "terminal": keywords(terminal_state_cost, params, 2 if self.trajectory else 1,
                                  "terminal_state_cost"),
        }

    def scaled(self, u: np.ndarray) -> np.ndarray:
        """The controls the functions see: u_scale · u (as pytorch_mppi: the samples and
        the bounds are in the unscaled controls)."""
        if self.u_scale == 1.0:
            return u
        u = u * np.float32(self.u_scale)
        u.setflags(write=False)
        return u

    def _kw(self, part: str) -> dict[str, np.ndarray]:
        return {name: self.params[name] for name in self.uses[part]}

    def dynamics(self, x: np.ndarray, u: np.ndarray, t: int) -> Any:
        args = (x, u, t) if self.step_dependent else (x, u)
        return self.dynamics_fn(*args, **self._kw("dynamics"))

    def running_cost(self, x: np.ndarray, u: np.ndarray, t: int) -> Any:
        args = (x, u, t) if self.step_dependent else (x, u)
        return self.running_cost_fn(*args, **self._kw("stage"))

    def terminal(self, *args: np.ndarray) -> Any:
        return self.terminal_fn(*args, **self._kw("terminal"))


def _checked(value: Any, shape: tuple[int, ...], name: str) -> tuple[bytes, np.ndarray]:
    """A function's result as float32 bytes and a read-only array of `shape` over them, or
    an error naming it (the user's own array is left as it is)."""
    a = np.asarray(value)
    if a.dtype.kind not in "fiub":
        raise TypeError(f"{name} returned {a.dtype} values; it must return numbers")
    if a.shape != shape:
        raise ValueError(f"{name} returned shape {a.shape}; it must return {shape}")
    raw = np.ascontiguousarray(a, dtype=np.float32).tobytes()
    return raw, np.frombuffer(raw, dtype=np.float32).reshape(shape)


class _Callbacks:
    """What the Rust planner calls to roll out the samples (or, before them, the mean and
    the candidates) one horizon step at a time, all rows at once: the user's functions,
    with their results checked and named. With M = `rollout_samples` > 1 each row is
    rolled out M times (the dynamics get M·rows rows, pytorch_mppi's M-major order) and
    the costs averaged, as pytorch_mppi does, with its variance term."""

    def __init__(self, model: _Model, n: int, m: int, rollouts: int, var_cost: float,
                 var_discount: float) -> None:
        self.model, self.n, self.m = model, n, m
        self.rollouts, self.var_cost, self.var_discount = rollouts, var_cost, var_discount
        self.states = self.controls = None
        self.path: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def step(self, t, x, u):
        x = np.frombuffer(x, dtype=np.float32).reshape(-1, self.n)
        u = self.model.scaled(np.frombuffer(u, dtype=np.float32).reshape(-1, self.m))
        rows, M = len(x), self.rollouts
        if M > 1:
            if t == 0:
                self.states = np.tile(x, (M, 1))
                self.states.setflags(write=False)
            x, u = self.states, np.tile(u, (M, 1))
            u.setflags(write=False)
        raw, nxt = _checked(self.model.dynamics(x, u, t), (M * rows, self.n), "dynamics")
        self.states, self.controls = nxt, u
        if self.model.trajectory:
            if t == 0:
                self.path, self.actions = [], []
            self.path.append(nxt.reshape(M, rows, self.n))
            self.actions.append(u.reshape(M, rows, self.m))
        return raw if M == 1 else raw[: rows * self.n * 4]

    def stage_costs(self, t, x, u):
        # The states and controls of this step's `step` (the same values the planner
        # hands back: the states it returned, its own controls).
        M = self.rollouts
        rows = len(self.states) // M
        raw, c = _checked(self.model.running_cost(self.states, self.controls, t), (M * rows,),
                          "running_cost")
        if M == 1:
            return raw
        c = c.reshape(M, rows)
        spread = c.var(axis=0, ddof=1) * np.float32(self.var_discount ** t)
        return (c.mean(axis=0) + np.float32(self.var_cost) * spread).astype(np.float32).tobytes()

    def terminal_costs(self, x):
        if self.model.terminal_fn is None:
            return None
        M = self.rollouts
        rows = len(self.states) // M
        if not self.model.trajectory:
            raw, c = _checked(self.model.terminal(self.states), (M * rows,), "terminal_state_cost")
            return raw if M == 1 else c.reshape(M, rows).mean(axis=0).astype(np.float32).tobytes()
        states, actions = np.stack(self.path, axis=2), np.stack(self.actions, axis=2)
        states.setflags(write=False)
        actions.setflags(write=False)
        c = np.asarray(self.model.terminal(states, actions))
        if c.dtype.kind not in "fiub":
            raise TypeError(f"terminal_state_cost returned {c.dtype} values; it must return numbers")
        if c.ndim > 2 or c.shape not in ((), (rows,), (1, rows), (M, rows)):
            raise ValueError(f"terminal_state_cost returned shape {c.shape}; it must return "
                             f"({rows},), (1, {rows}) or ({M}, {rows})")
        c = np.broadcast_to(c.astype(np.float32), (M, rows))
        return c.mean(axis=0).astype(np.float32).tobytes()


class _Params(MutableMapping):
    """`mppi.params`: the parameters by name, read-only arrays; setting one updates the
    planner from the next command on, without tracing again."""

    def __init__(self, owner: MPPI) -> None:
        self._owner = owner

    def __getitem__(self, name: str) -> np.ndarray:
        return self._owner._params[name]

    def __setitem__(self, name: str, value: Any) -> None:
        self._owner.set_params(**{name: value})

    def __delitem__(self, name: str) -> None:
        raise TypeError("a parameter cannot be removed: the programs read it")

    def __iter__(self) -> Iterator[str]:
        return iter(self._owner._params)

    def __len__(self) -> int:
        return len(self._owner._params)

    def __repr__(self) -> str:
        return repr(dict(self._owner._params))


class MPPI:
    """MPPI over your own model, with pytorch_mppi's signature and numpy instead of torch.

    `dynamics(x, u) -> next` and `running_cost(x, u) -> cost` are batched: x is (K, nx),
    u is (K, m), float32 (read-only); next is (K, nx), cost (K,) of the state reached.
    With `step_dependent_dynamics=True` both also receive the horizon step t. The
    terminal cost takes either form, told apart by its signature: tmppi's
    `terminal_state_cost(x) -> (K,)` sees the last states; pytorch_mppi's
    `terminal_state_cost(states, actions)` (two positional parameters without a
    default) gets the trajectories, (M, K, T, nx) and (M, K, T, m) with M =
    `rollout_samples`, and returns (K,), (1, K) or (M, K). A single bound is mirrored
    as pytorch_mppi mirrors it (`u_max` alone: [-u_max, u_max]). `noise_sigma` is the
    noise **covariance** (m, m), as in pytorch_mppi; it must be diagonal (tmppi draws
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

    pytorch_mppi's options: `sample_null_action` (one sample is the zero plan),
    `noise_abs_cost` (|eps| in the control cost), `rollout_samples` M with
    `rollout_var_cost` and `rollout_var_discount` (each sample rolled out M times,
    for stochastic dynamics; a traced model is deterministic, so it is rolled out
    once), `u_scale`, `U_init`, `u_per_command`; `noise_mu` must be zero, `device` is
    ignored, and there is no `specific_action_sampler`: `propose(state)` (or
    `command(state, candidate=...)`) offers plans as candidates beside the mean
    instead. `params={"goal": ...}` are named inputs that each function takes as a
    keyword argument of that name (traced as the program's parameters), set between
    commands by `mppi.params["goal"] = ...` or `set_params(goal=...)`.

    `model` (what `tmppi.train` returns on a `tmppi.Task` of these functions, or its
    folder) adds the
    learned warm start: each command, the network reads [state ‖ params] (its history
    the recent ones) and proposes a plan that enters as `proposal` says: "candidate"
    (the default) beside the plan and the plan shifted, under the engine's candidate
    rule (`solution["chosen_candidate"]` says which won), or "replace" as the mean. A
    model of another task, or of these functions changed since it was trained, is
    refused, naming the program that differs; the model must trace.

    `**config` takes the engine's other settings by name (`iterations`, `smoothing`,
    `exploration`, `warm_start`, `control_cost`, `threads`, `chunk_size`,
    `vector_unit`; docs/python.md says what each does); `mppi.config` is every setting
    in effect.

    `seed` (0 unless given) seeds tmppi's own noise streams: two planners made alike
    give the same plans, run after run (pytorch_mppi draws from torch's global
    generator instead); give each independent run its own seed.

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
        device: Any = "cpu",
        terminal_state_cost=None,
        lambda_: float = 1.0,
        noise_mu=None,
        u_min=None,
        u_max=None,
        u_init=None,
        U_init=None,
        u_scale: float = 1.0,
        u_per_command: int = 1,
        step_dependent_dynamics: bool = False,
        rollout_samples: int = 1,
        rollout_var_cost: float = 0.0,
        rollout_var_discount: float = 0.95,
        sample_null_action: bool = False,
        specific_action_sampler=None,
        noise_abs_cost: bool = False,
        *,
        seed: int = 0,
        compile: bool | str = "auto",
        params: dict[str, Any] | None = None,
        propose: Callable | None = None,
        model: Any = None,
        proposal: str = "candidate",
        **config: Any,
    ) -> None:
        nx = _args.count(nx, "nx")
        num_samples = _args.count(num_samples, "num_samples")
        horizon = _args.count(horizon, "horizon")
        lambda_ = _args.number(lambda_, "lambda_", positive=True)
        u_scale = _args.number(u_scale, "u_scale", nonzero=True)
        u_per_command = _args.count(u_per_command, "u_per_command")
        rollout_samples = _args.count(rollout_samples, "rollout_samples")
        rollout_var_cost = _args.number(rollout_var_cost, "rollout_var_cost", float32=False)
        rollout_var_discount = _args.number(rollout_var_discount, "rollout_var_discount",
                                            float32=False)
        step_dependent_dynamics = _args.flag(step_dependent_dynamics, "step_dependent_dynamics")
        sample_null_action = _args.flag(sample_null_action, "sample_null_action")
        noise_abs_cost = _args.flag(noise_abs_cost, "noise_abs_cost")
        seed = _args.seed(seed)
        if isinstance(compile, str):
            _args.text(compile, "compile", ("auto",))
        else:
            try:
                compile = _args.flag(compile, "compile")
            except TypeError:
                raise TypeError(f"compile: expected 'auto', True or False, got {compile!r} "
                                f"({type(compile).__name__})") from None
        proposal = _args.text(proposal, "proposal", ("candidate", "replace"))
        config = _args.settings(config)
        if specific_action_sampler is not None:
            raise ValueError("tmppi.MPPI has no specific_action_sampler: propose=f, f(state) "
                             "returning plans (T, m) or (c, T, m), offers them as candidates "
                             "beside the mean (they are samples too)")
        if config.get("record_rollouts"):
            raise ValueError("tmppi.MPPI keeps no sampled trajectories (pytorch_mppi's "
                             "`states`): mppi.get_rollouts(state, U=mppi.perturbed_action) "
                             "rolls the last step's samples out through your model, "
                             "(K, T, nx)")
        cov = np.atleast_2d(_args.array(noise_sigma, "noise_sigma"))
        m = cov.shape[0]
        if cov.shape != (m, m):
            raise ValueError(f"noise_sigma must be a square covariance, not shape {cov.shape}")
        if np.any(cov != np.diag(np.diag(cov))):
            raise ValueError("noise_sigma must be diagonal: tmppi draws independent noise per control")
        if np.any(~np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            raise ValueError(f"noise_sigma's diagonal must be positive and finite, not {np.diag(cov)}")
        if noise_mu is not None and np.any(_args.array(noise_mu, "noise_mu") != 0):
            raise ValueError("noise_mu must be zero (or None): tmppi's noise has mean zero; "
                             "bias the plan through U, U_init or u_init instead")

        def bound(b, fill, name):
            if b is None:
                return [fill] * m
            if b.size not in (1, m):
                raise ValueError(f"{name} has {b.size} entries for {m} controls")
            b = np.broadcast_to(b.ravel(), (m,))
            if np.any(np.isnan(b)):
                raise ValueError(f"{name} has NaN: {b}")
            return [float(v) for v in b]

        # pytorch_mppi mirrors a single-sided bound: u_max alone means [-u_max, u_max].
        u_min = None if u_min is None else _args.array(u_min, "u_min")
        u_max = None if u_max is None else _args.array(u_max, "u_max")
        if u_min is None and u_max is not None:
            u_min = -u_max
        elif u_max is None and u_min is not None:
            u_max = -u_min
        lower, upper = bound(u_min, -np.inf, "u_min"), bound(u_max, np.inf, "u_max")
        settings = {
            "samples": num_samples,
            "horizon": horizon,
            "temperature": lambda_,
            "noise_sigma": [float(s) for s in np.sqrt(np.diag(cov))],
            "exploration": 0.0,
            "warm_start": "shift",
            "control_cost": True,
            "threads": 1,
        }
        if sample_null_action:
            settings["sample_null_action"] = True
        if noise_abs_cost:
            settings["noise_abs_cost"] = True
        # pytorch_mppi's default: zeros appended when the plan shifts.
        u_init = np.zeros(m) if u_init is None else _args.array(u_init, "u_init").ravel()
        if u_init.size not in (1, m):
            raise ValueError(f"u_init has {u_init.size} entries for {m} controls")
        settings["u_init"] = _args.floats(np.broadcast_to(u_init, (m,)), "u_init")
        settings.update(config)
        self._params = parameter_values(params)
        self._model = _Model(dynamics, running_cost, terminal_state_cost,
                             step_dependent_dynamics, u_scale, self._params)
        if model is not None and compile is False:
            raise ValueError("model: a learned warm start needs the traced model, not compile=False")
        # A model folder, or a tmppi.Model loaded from one.
        folder = getattr(model, "path", model)
        self._learned = None if model is None else (str(folder), proposal)
        self._bounds, self._compile, self._propose = (lower, upper), compile, propose
        self.nx, self.nu = nx, m
        self.u_per_command = u_per_command
        self.M, self.rollout_var_cost = rollout_samples, rollout_var_cost
        self.rollout_var_discount = rollout_var_discount
        self.seed = seed
        # pytorch_mppi's attributes, for code that reads them.
        self.F, self.running_cost, self.terminal_state_cost = dynamics, running_cost, terminal_state_cost
        self.step_dependency, self.u_scale = step_dependent_dynamics, u_scale
        self.lambda_, self.d = lambda_, device
        self.noise_sigma, self.noise_sigma_inv = cov, np.diag(1.0 / np.diag(cov))
        self.noise_mu = np.zeros(m)
        self.u_min, self.u_max = np.asarray(lower), np.asarray(upper)
        self.sample_null_action, self.noise_abs_cost = sample_null_action, noise_abs_cost
        self.state = self.info = None
        self._build(settings)
        self.u_init = np.asarray(self.config["u_init"], dtype=np.float32)
        if U_init is not None:
            self.U = U_init

    def _build(self, settings: dict[str, Any]) -> None:
        """The planner of these settings: the model traced (or called back), reset."""
        model, fns = None, self._model
        compile, (lower, upper) = self._compile, self._bounds
        if compile is not False:
            try:
                traced = trace_model(
                    fns.dynamics_fn, fns.running_cost_fn, fns.terminal_fn, self.nx, self.nu,
                    int(settings["samples"]), fns.step_dependent,
                    params={name: v.shape for name, v in self._params.items()}, uses=fns.uses,
                    trajectory=fns.trajectory, horizon=int(settings["horizon"]),
                    u_scale=fns.u_scale)
                model = json.dumps(traced)
            except TraceError as e:
                if compile is True or self._learned is not None:
                    raise
                warnings.warn(f"{e}; tmppi.MPPI calls the model back instead (compile=False "
                              "says so without this warning)", RuntimeWarning, stacklevel=3)
        values = [float(v) for a in self._params.values() for v in a.ravel()]
        try:
            learned, proposal = self._learned or (None, "candidate")
            self.core = _tmppi.ModelPlanner(_args.dumps(settings), self.nx, lower, upper, model,
                                            values, learned, proposal)
        except ValueError as e:
            if model is None or "the traced" not in str(e) or compile is True or learned:
                raise
            warnings.warn(f"{e}; tmppi.MPPI calls the model back instead", RuntimeWarning,
                          stacklevel=3)
            self.core = _tmppi.ModelPlanner(_args.dumps(settings), self.nx, lower, upper)
        self.config = json.loads(self.core.config)
        self._compiled = self.core.compiled
        self.K, self.T = self.config["samples"], self.config["horizon"]
        self._callbacks = _Callbacks(fns, self.nx, self.nu, self.M, self.rollout_var_cost,
                                     self.rollout_var_discount)
        self.core.reset(self.seed)

    def _rebuild(self, **changes: Any) -> None:
        """The planner built again with `changes` to its settings, the plan kept (cut, or
        extended with `u_init`, to the new horizon); the noise streams start again."""
        plan = self.U
        self._build(dict(self.config, **changes))
        fill = np.asarray(self.config["u_init"], dtype=np.float32)
        rows = [plan[t] if t < len(plan) else fill for t in range(self.T)]
        self.U = np.stack(rows)

    def change_horizon(self, horizon: int) -> None:
        """Plans over `horizon` steps from now on, as pytorch_mppi's `change_horizon`: the
        plan is cut, or extended with `u_init`; the noise streams start again from the
        seed."""
        self._rebuild(horizon=_args.count(horizon, "horizon"))

    def compile(self, **kwargs: Any) -> None:
        """pytorch_mppi's `compile` (torch.compile of the hot path): here the model is
        traced already unless it cannot be, so this traces a model that runs on the
        callbacks, keeping the plan, or raises `tmppi.TraceError` saying why it cannot."""
        if self._compiled:
            return
        self._compile = True
        self._rebuild()

    def get_rollouts(self, state, num_rollouts: int = 1, U=None) -> np.ndarray:
        """The states (num_rollouts, T, nx) the plan (or `U`, (T, m)) reaches from `state`
        ((nx,), or (num_rollouts, nx) start states), after each control, as
        pytorch_mppi's `get_rollouts`: the model's own numpy function, called on real
        arrays (a deterministic model gives the same rollout each time). `U` may also be
        one plan per rollout, (n, T, m), e.g. `mppi.perturbed_action`: the states
        (n, T, nx) each reaches (from `state`, or from its own start state)."""
        a = np.asarray(state, dtype=np.float32).reshape(-1, self.nx)
        plans = self.U[None] if U is None else np.asarray(U, dtype=np.float32)
        if plans.ndim != 3:
            plans = plans.reshape(1, -1, self.nu)
        elif plans.shape[2] != self.nu:
            raise ValueError(f"U must be a plan (T, {self.nu}) or plans (n, T, {self.nu}), "
                             f"not shape {plans.shape}")
        num_rollouts = _args.count(num_rollouts, "num_rollouts")
        n = len(plans) if len(plans) > 1 else num_rollouts if len(a) == 1 else len(a)
        if len(a) == 1:
            a = np.repeat(a, n, axis=0)
        if len(a) != n:
            raise ValueError(f"{len(a)} start states for {n} plans")
        x = np.array(a)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"state has a non-finite entry: {state}")
        plans = np.broadcast_to(plans, (n,) + plans.shape[1:])
        states = []
        for t in range(plans.shape[1]):
            us = self._model.scaled(np.array(plans[:, t]))
            x = np.asarray(self._model.dynamics(x, us, t), dtype=np.float32)[:, :self.nx]
            states.append(x)
        return np.stack(states, axis=1)

    @property
    def compiled(self) -> bool:
        """Whether the traced programs run (else the callbacks)."""
        return self._compiled

    def _candidates(self, plans: Any, what: str) -> np.ndarray:
        a = np.asarray(plans, dtype=np.float32)
        if a.shape == (self.T, self.nu):
            return a[None]
        if a.ndim != 3 or a.shape[1:] != (self.T, self.nu):
            raise ValueError(f"{what} must be a plan ({self.T}, {self.nu}) or plans "
                             f"(c, {self.T}, {self.nu}), not shape {a.shape}")
        return a

    def command(self, state, shift_nominal_trajectory: bool = True, info: Any = None,
                candidate: Any = None) -> np.ndarray:
        """Shifts the plan, plans from `state` (nx,) and returns the first control (m,),
        or with `u_per_command` = n > 1 the plan's first n, (n, m).

        `shift_nominal_trajectory=False` refines the plan as it is, without shifting it
        (pytorch_mppi's). `candidate`, a plan (T, m) from this state or plans (c, T, m),
        is offered beside the mean, with what `propose(state)` returns: the engine's
        candidate rule rolls the mean and each candidate out without noise, samples
        around the cheapest (`solution["chosen_candidate"]`: 0 the mean, i the i-th
        candidate) and keeps them all among the samples; at most 7 a command, clamped
        to the bounds, one with a non-finite entry skipped
        (`solution["rejected_candidates"]`). `info` is kept as `mppi.info`."""
        self.info = info
        x = _vector(state, self.nx, "state")
        self.state = np.frombuffer(x, dtype=np.float32).copy()
        plans = []
        if self._propose is not None:
            proposed = self._propose(self.state.copy())
            if proposed is not None:
                plans.append(self._candidates(proposed, "what propose returned"))
        if candidate is not None:
            plans.append(self._candidates(candidate, "candidate"))
        options = dict(candidates=np.concatenate(plans).tobytes() if plans else None,
                       shift=_args.flag(shift_nominal_trajectory, "shift_nominal_trajectory"))
        if self._compiled:
            u = self.core.command(x, **options)
        else:
            u = self.core.command(x, self._callbacks, **options)
        if not self.core.planned:
            warnings.warn("tmppi.MPPI: every rollout's cost was NaN or infinite, so the plan was "
                          "kept as it was (solution['status'] is 'nofinitecost')", RuntimeWarning,
                          stacklevel=2)
        if self.u_per_command > 1:
            return self.U[: self.u_per_command].copy()
        return np.frombuffer(bytearray(u), dtype=np.float32)

    def reset(self, seed: int | None = None) -> None:
        """Forgets the plan (zeros) and reseeds the noise (the same seed without one)."""
        self.seed = self.seed if seed is None else _args.seed(seed)
        self.core.reset(self.seed)

    @property
    def params(self) -> MutableMapping:
        """The parameters by name (read-only arrays); `mppi.params["goal"] = ...` sets one
        (same shape, finite) from the next command on, without tracing again."""
        return _Params(self)

    def set_params(self, **values: Any) -> None:
        """Sets parameters by name (`set_params(goal=[1, 2])`): same shapes, finite; the
        traced programs and the callbacks see them from the next command on."""
        for name in values:
            if name not in self._params:
                raise KeyError(f"no parameter {name!r}; the parameters are {list(self._params)}")
        new = {name: parameter(name, v, self._params[name].shape) for name, v in values.items()}
        if self._compiled:
            merged = dict(self._params, **new)
            flat = np.concatenate([a.ravel() for a in merged.values()]).astype(np.float32)
            self.core.set_params(flat.tobytes())
        self._params.update(new)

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

    def get_action_sequence(self) -> np.ndarray:
        """The plan (T, m), as pytorch_mppi's."""
        return self.U

    def shift_nominal_trajectory(self) -> None:
        """Shifts the plan one step earlier, `u_init` appended, as pytorch_mppi's (for a
        command with `shift_nominal_trajectory=False` after it)."""
        plan = self.U
        self.U = np.concatenate([plan[1:], self.u_init[None]])

    def get_params(self) -> str:
        """The settings in a line, as pytorch_mppi's."""
        return (f"K={self.K} T={self.T} M={self.M} lambda={self.lambda_} "
                f"noise_mu={self.noise_mu} noise_sigma={self.noise_sigma}").replace("\n", ",")

    @property
    def cost_total(self) -> np.ndarray:
        """The last step's sample costs, (K,)."""
        return _floats(self.core.costs(), (self.K,))

    @property
    def cost_total_non_zero(self) -> np.ndarray:
        """exp(-(S_k - min S) / lambda), the weights before their normalisation, (K,)."""
        s = self.cost_total
        return np.exp(-(s - s.min()) / np.float32(self.lambda_)).astype(np.float32)

    @property
    def omega(self) -> np.ndarray:
        """The last step's sample weights, (K,)."""
        return _floats(self.core.weights(), (self.K,))

    @property
    def perturbed_action(self) -> np.ndarray:
        """The last step's clamped samples, (K, T, m)."""
        return _floats(self.core.samples(), (self.K, self.T, self.nu))

    @property
    def noise(self) -> np.ndarray:
        """The last step's noise after the clamp, the samples less the mean U they were
        drawn around (the pinned ones too), (K, T, m), as pytorch_mppi's."""
        mean = _floats(self.core.mean(), (self.T, self.nu))
        return self.perturbed_action - mean[None]

    @property
    def solution(self) -> dict[str, Any]:
        """The last step: plan (T, m), status, min and mean cost, ESS, finite samples, the
        chosen and rejected candidates and the planning time (ms, the callbacks'
        included)."""
        s = self.core.solution()
        s["plan"] = _floats(s["plan"], (-1, s["control_dim"]))
        return s
