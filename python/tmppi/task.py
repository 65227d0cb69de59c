"""`Task`: a task defined in Python, whose episodes run natively through `collect`,
`train` and `evaluate` as the built-in tasks' do.

The model (dynamics, running cost, optional terminal cost and success test) is traced
once into programs (`tmppi::program`), as `tmppi.MPPI` traces it, and must trace: an
episode, its planner and the learned warm start then run in Rust, on every core, with
the GIL released. Python is called only for `reset(seed)`, once an episode, for its
start state and parameters.
"""

from __future__ import annotations

import json
from typing import Any, Callable

import numpy as np

from . import _args, _tmppi
from ._params import keywords, parameter, takes_trajectory
from .trace import TraceError, trace_model, trace_state_function

__all__ = ["Task"]

# The settings a Task's pipeline takes where a keyword argument gives none: the built-in
# quick profile's teacher model (a one-pass MLP of two hidden layers of 128, L1), its
# collection sizes, and an evaluation of 100 held-out starts. `section` builds them.
_TRAIN = {
    "architecture": "mlp", "d_model": 128, "heads": 4, "encoder_layers": 2,
    "decoder_layers": 1, "feed_forward": 256, "dropout": 0.0, "batch_size": 128,
    "learning_rate": 1e-3, "epochs": 60, "patience": 10, "seed": 0, "huber_delta": 0.0,
}
PROFILE = "task"
"""The name of the settings a Task's jobs run with (in default folder names:
runs/data-NAME-task, runs/model-NAME-task, runs/eval-NAME-task)."""


def section(samples: int, temperature: float, *, maps: int = 40, teacher_samples: int | None = None,
            teacher_iterations: int = 2, architecture: str | None = None, epochs: int | None = None,
            episodes: int = 100, eval_samples: list[int] | None = None,
            front_samples: list[int] | None = None,
            baseline_ladder: list[int] | None = None) -> dict[str, Any]:
    """A task's settings (a profile's section, `[TASK.collect]`, `[TASK.train]`, …, as
    data): collection of `maps` episodes at K = `samples`, the teacher at K =
    `teacher_samples` (4 × samples unless given) with `teacher_iterations`, the model
    (`architecture`, "mlp" unless given), and the evaluation of `episodes` held-out
    starts at `eval_samples` (50, 100, 200, 500 unless given). Every value is checked
    as `tmppi._args` checks arguments, named by its keyword."""
    samples = _args.count(samples, "samples")
    temperature = _args.number(temperature, "temperature", positive=True)
    train = dict(_TRAIN)
    if architecture is not None:
        train["architecture"] = _args.text(architecture, "architecture", ("mlp", "transformer"))
    if epochs is not None:
        train["epochs"] = _args.count(epochs, "epochs")
    collect = {"maps": _args.count(maps, "maps"), "samples": samples, "maps_per_shard": 4}
    teacher = dict(collect, teacher={
        "samples": (_args.count(teacher_samples, "teacher_samples")
                    if teacher_samples is not None else 4 * samples),
        "iterations": _args.count(teacher_iterations, "teacher_iterations"),
        "temperature": temperature,
        "repeat_every": 4,
    })
    return {
        "collect": collect,
        "train": train,
        "eval": {
            "episodes": _args.count(episodes, "episodes"),
            "samples": (_args.integers(eval_samples, "eval_samples", empty=False)
                        if eval_samples is not None else [50, 100, 200, 500]),
            "moving_obstacles": [0],
            "front_samples": (_args.integers(front_samples, "front_samples")
                              if front_samples is not None else [10, 20]),
            "baseline_ladder": (_args.integers(baseline_ladder, "baseline_ladder")
                                if baseline_ladder is not None else []),
        },
        "teacher": {"collect": teacher, "train": dict(train)},
    }


def _shape(a: np.ndarray) -> str:
    return str(tuple(a.shape))


class _Starts:
    """What the Rust task calls for an episode's start: the user's `reset(seed)`, its
    state and parameters checked against the task's (the parameters' names and shapes
    are reset(0)'s) and returned as float32 bytes. It holds no reference to the Task."""

    def __init__(self, name: str, reset: Callable, nx: int, shapes: dict[str, tuple[int, ...]]):
        self.name, self.reset, self.nx, self.shapes = name, reset, nx, shapes

    def split(self, seed: int, result: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """The state and the parameters of what reset returned."""
        if isinstance(result, tuple):
            if len(result) != 2 or not isinstance(result[1], dict):
                raise ValueError(f"reset({seed}) of the task {self.name!r} returned a tuple of "
                                 f"{len(result)}: it must return the state, or (state, "
                                 "{name: array})")
            state, params = result
        else:
            state, params = result, {}
        try:
            x = np.array(state, dtype=np.float32)
        except (TypeError, ValueError) as e:
            raise ValueError(f"reset({seed}) of the task {self.name!r} returned a state that is "
                             f"not an array of numbers: {e}") from None
        return x, params

    def check(self, seed: int, x: np.ndarray, params: dict[str, Any]) -> list[np.ndarray]:
        """The parameters in the task's order, every shape and value checked."""
        who = f"reset({seed}) of the task {self.name!r}"
        if x.shape != (self.nx,):
            raise ValueError(f"{who} returned a state of shape {_shape(x)}; the task's states "
                             f"have shape ({self.nx},)")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{who} returned a state with a non-finite entry: {x}")
        given, wanted = set(params), set(self.shapes)
        if given != wanted:
            missing, extra = sorted(wanted - given), sorted(given - wanted)
            parts = ([f"missing {', '.join(map(repr, missing))}"] if missing else []) + (
                [f"{', '.join(map(repr, extra))} not among reset(0)'s"] if extra else [])
            raise ValueError(f"{who} returned the parameters {sorted(given)} where reset(0) gave "
                             f"{sorted(wanted)} ({'; '.join(parts)}): every episode has the "
                             "same parameters")
        values = []
        for name, shape in self.shapes.items():
            try:
                a = np.array(params[name], dtype=np.float32)
            except (TypeError, ValueError) as e:
                raise ValueError(f"{who}: the parameter {name!r} is not an array of numbers: "
                                 f"{e}") from None
            if a.shape != shape:
                raise ValueError(f"{who} returned the parameter {name!r} of shape {_shape(a)}, "
                                 f"but reset(0) gave it shape {shape}: a parameter keeps its "
                                 "shape in every episode (its programs were traced for it)")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{who} returned the parameter {name!r} with a non-finite "
                                 f"entry: {a}")
            values.append(a)
        return values

    def __call__(self, seed: int) -> tuple[bytes, bytes]:
        seed = int(seed)
        x, params = self.split(seed, self.reset(seed))
        values = self.check(seed, x, params)
        flat = (np.concatenate([v.ravel() for v in values]) if values
                else np.zeros(0, dtype=np.float32))
        return x.tobytes(), flat.astype(np.float32).tobytes()


class Task:
    """A task defined in Python: a model, where its episodes start, and their budget.

    `dynamics(x, u) -> next` and `running_cost(x, u) -> cost` are batched numpy functions
    as in `tmppi.MPPI` (x (K, nx), u (K, m), float32; next (K, nx), cost (K,) of the
    state reached); `terminal_state_cost` takes either of `tmppi.MPPI`'s forms; with
    `step_dependent_dynamics=True` dynamics and running_cost also get the horizon step t
    (an episode's own step applies t = 0). `success(x) -> (K,)` (bools or 0/1) ends an
    episode as a success where it holds on the state reached; without it an episode
    runs to its `steps`. A state that is no longer finite ends it as a failure.

    `reset(seed) -> state` (nx,), or `(state, {name: array})` with the episode's
    parameters (a goal, obstacle centres: scalars, vectors or tables (N, j)), which
    each function takes as keyword arguments by name, as `tmppi.MPPI`'s `params`. The
    parameters' names and shapes are those of `reset(0)`, and every episode must give
    the same ones; values must be finite. Python runs `reset` once per episode, and
    nothing else: every function is traced at construction, and one that does not
    trace raises `tmppi.TraceError` naming it.

    `u_min`, `u_max` (one alone is mirrored, as in `tmppi.MPPI`), `noise_sigma` (the
    noise covariance, diagonal), `horizon`, `samples` (K) and `lambda_` are the task's
    MPPI, over the study's settings as the built-in tasks have them (the plan kept for
    the next step, a fifth of the samples pure noise, no control-cost term), so that
    the evaluation's "MPPI" and "MPPI+shift" are the study's two baselines; `**config`
    sets the engine's other settings by name (`warm_start="shift"`,
    `control_cost=True` and `exploration=0` are pytorch_mppi's; `iterations`,
    `smoothing`, …).
    The learned warm start sees the state and the parameters, [x ‖ p], over its recent
    history.

    `tmppi.collect(task, ...)`, `tmppi.train(data, ...)` and `tmppi.evaluate(task, model,
    ...)` take it; the task's description, with the checksums of its programs, goes
    into the dataset and the model, and a model or a dataset of other programs is
    refused, naming the program that changed.
    """

    def __init__(
        self,
        name: str,
        dynamics: Callable,
        running_cost: Callable,
        nx: int,
        u_min: Any,
        u_max: Any,
        noise_sigma: Any,
        reset: Callable,
        steps: int,
        horizon: int = 15,
        samples: int = 1000,
        lambda_: float = 1.0,
        success: Callable | None = None,
        terminal_state_cost: Callable | None = None,
        step_dependent_dynamics: bool = False,
        state_names: list[str] | None = None,
        control_names: list[str] | None = None,
        **config: Any,
    ) -> None:
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"name must be a non-empty string, not {name!r}")
        if any(c in name for c in "/\\") or name != name.strip():
            raise ValueError(f"name {name!r} must not hold a slash or spaces at its ends: it "
                             "names the task's folders")
        if name in _tmppi.tasks():
            raise ValueError(f"name {name!r} is a built-in task's: give the task a name of its "
                             "own (its files and models are told apart by it)")
        if not callable(reset):
            raise TypeError(f"reset must be a function reset(seed), not {type(reset).__name__}")
        nx, steps = _args.count(nx, "nx"), _args.count(steps, "steps")
        horizon, samples = _args.count(horizon, "horizon"), _args.count(samples, "samples")
        lambda_ = _args.number(lambda_, "lambda_", positive=True)
        step_dependent_dynamics = _args.flag(step_dependent_dynamics, "step_dependent_dynamics")
        config = _args.settings(config)
        cov = np.atleast_2d(_args.array(noise_sigma, "noise_sigma"))
        m = cov.shape[0]
        if cov.shape != (m, m):
            raise ValueError(f"noise_sigma must be a square covariance, not shape {cov.shape}")
        if np.any(cov != np.diag(np.diag(cov))):
            raise ValueError("noise_sigma must be diagonal: tmppi draws independent noise per "
                             "control")
        if np.any(~np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            raise ValueError(f"noise_sigma's diagonal must be positive and finite, not "
                             f"{np.diag(cov)}")
        lower, upper = _bounds(u_min, u_max, m)
        self.name, self.nx, self.nu, self.steps = name, nx, m, steps
        self.horizon, self.samples, self.lambda_ = horizon, samples, lambda_
        self.noise_sigma = cov
        self.u_min, self.u_max = np.asarray(lower), np.asarray(upper)
        self.state_names = _names(state_names, nx, "x", "state_names")
        self.control_names = _names(control_names, m, "u", "control_names")

        # The parameters' names and shapes: reset(0)'s.
        probe = _Starts(name, reset, nx, {})
        x0, params0 = probe.split(0, reset(0))
        if not isinstance(params0, dict):
            raise TypeError(f"reset(0) of the task {name!r} returned parameters of type "
                            f"{type(params0).__name__}, not a dict of names to arrays")
        shapes = {}
        for key, value in params0.items():
            if not (isinstance(key, str) and key.isidentifier()):
                raise ValueError(f"reset(0) of the task {name!r}: a parameter's name must be a "
                                 f"Python identifier, not {key!r}")
            shapes[key] = parameter(key, value, None).shape
        starts = _Starts(name, reset, nx, shapes)
        starts.check(0, x0, params0)
        self.params = dict(shapes)
        self._starts = starts

        self.dynamics, self.running_cost = dynamics, running_cost
        self.terminal_state_cost, self.success = terminal_state_cost, success
        self.step_dependent_dynamics = step_dependent_dynamics
        taken = 3 if self.step_dependent_dynamics else 2
        trajectory = terminal_state_cost is not None and takes_trajectory(terminal_state_cost, shapes)
        uses = {
            "dynamics": keywords(dynamics, shapes, taken, "dynamics"),
            "stage": keywords(running_cost, shapes, taken, "running_cost"),
            "terminal": keywords(terminal_state_cost, shapes, 2 if trajectory else 1,
                                 "terminal_state_cost"),
        }
        try:
            programs = trace_model(dynamics, running_cost, terminal_state_cost, nx, m, samples,
                                   self.step_dependent_dynamics, params=shapes, uses=uses,
                                   trajectory=trajectory, horizon=horizon)
            programs["success"] = None if success is None else trace_state_function(
                success, nx, samples, "success",
                params=shapes, uses=keywords(success, shapes, 1, "success"))
        except TraceError as e:
            raise TraceError(f"the task {name!r}: {e}. A task's model must trace (its episodes "
                             "run natively); see docs/python.md for what traces") from None
        self.programs = programs

        settings = {
            "samples": samples,
            "horizon": horizon,
            "temperature": lambda_,
            "noise_sigma": [float(s) for s in np.sqrt(np.diag(cov))],
        }
        settings.update(config)
        values = [float(v) for a in starts.check(0, x0, params0) for v in a.ravel()]
        self.core = _tmppi.ProgramTask(
            name, json.dumps(programs), nx, lower, upper,
            [(key, int(np.prod(shape, dtype=int))) for key, shape in shapes.items()], values,
            steps, _args.dumps(settings), self.state_names, self.control_names, starts)
        self.config = json.loads(self.core.config)

    @property
    def description(self) -> dict[str, Any]:
        """What the dataset and the model record of the task: its name, names, bounds,
        parameters, step budget and its programs' checksums (`programs_sha256`)."""
        return json.loads(self.core.description)

    def start(self, seed: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The start state and parameters of episode `seed`, as the jobs see them
        (checked, float32)."""
        seed = _args.seed(seed)
        x, params = self._starts.split(seed, self._starts.reset(seed))
        values = self._starts.check(seed, x, params)
        return x, dict(zip(self.params, values))

    def section(self, **overrides: Any) -> dict[str, Any]:
        """The task's pipeline settings (see `tmppi.task.section`), K and λ the task's."""
        return section(self.samples, self.lambda_, **overrides)

    def __repr__(self) -> str:
        return (f"tmppi.Task({self.name!r}, nx={self.nx}, nu={self.nu}, steps={self.steps}, "
                f"params={self.params})")


def _bounds(u_min: Any, u_max: Any, m: int) -> tuple[list[float], list[float]]:
    """The bounds as tmppi.MPPI takes them: one alone is mirrored (u_max alone means
    [-u_max, u_max]); neither is unbounded."""
    u_min = None if u_min is None else _args.array(u_min, "u_min")
    u_max = None if u_max is None else _args.array(u_max, "u_max")
    if u_min is None and u_max is not None:
        u_min = -u_max
    elif u_max is None and u_min is not None:
        u_max = -u_min

    def bound(b: Any, fill: float, name: str) -> list[float]:
        if b is None:
            return [fill] * m
        if b.size not in (1, m):
            raise ValueError(f"{name} has {b.size} entries for {m} controls")
        b = np.broadcast_to(b.ravel(), (m,))
        if np.any(np.isnan(b)):
            raise ValueError(f"{name} has NaN: {b}")
        return [float(v) for v in b]

    return bound(u_min, -np.inf, "u_min"), bound(u_max, np.inf, "u_max")


def _names(names: list[str] | None, n: int, prefix: str, what: str) -> list[str]:
    if names is None:
        return [f"{prefix}{i}" for i in range(n)]
    names = [str(v) for v in names]
    if len(names) != n:
        raise ValueError(f"{what} has {len(names)} names for {n} entries")
    return names
