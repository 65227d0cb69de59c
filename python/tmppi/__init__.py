"""tmppi from Python: the study's tasks as gymnasium environments, the MPPI planner
over them (and TransformerMPPI with a trained model), datasets and models.

MPPI samples K noisy control sequences around a mean plan, rolls each out through the
dynamics, and averages them with weights exp(-cost / lambda). Dynamics, costs and the
planner run in Rust; arrays come back as float32 numpy arrays.

    import tmppi
    env = tmppi.make("nav2d")
    planner = tmppi.Planner(env, samples=500)
    episode = tmppi.run_episode(env, planner, seed=3)   # = `tmppi run --seed 3 --samples 500`
    episode.termination, episode.steps, episode.states.shape
"""

from __future__ import annotations

import csv
import json
import pathlib
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _tmppi
from ._tmppi import tasks, methods, vector_unit

__version__ = _tmppi.__version__

# The planner gives the same plans on every vector unit, but on an x86-64 CPU without
# AVX2 and FMA many times slower: say so rather than be silently slow.
_slow_baseline = _tmppi.slow_baseline_warning()
if _slow_baseline is not None:
    warnings.warn(_slow_baseline, RuntimeWarning)

__all__ = [
    "make",
    "MPPI",
    "TaskEnv",
    "Planner",
    "Episode",
    "run_episode",
    "Dataset",
    "Model",
    "Evaluation",
    "collect",
    "train",
    "evaluate",
    "tasks",
    "methods",
    "vector_unit",
]

try:  # gymnasium is optional: without it the envs have no spaces, and work the same.
    import gymnasium as _gym

    _EnvBase: Any = _gym.Env
except ImportError:  # pragma: no cover - exercised only without gymnasium
    _gym = None
    _EnvBase = object


_F32 = np.dtype(np.float32)


def _floats(data: bytes, shape: tuple[int, ...]) -> np.ndarray:
    """float32 bytes from the Rust side as a writable array of `shape`."""
    return np.frombuffer(bytearray(data), dtype=np.float32).reshape(shape)


def _vector(x: Any, length: int, what: str) -> bytes:
    """`x` as `length` float32 values (bytes), or a ValueError naming `what` (the Rust
    side refuses non-finite values)."""
    a = np.asarray(x, dtype=np.float32)
    if a.shape != (length,):
        raise ValueError(f"{what} must have shape ({length},), not {a.shape}")
    return a.tobytes()


class TaskEnv(_EnvBase):
    """An episode of a built-in task as a gymnasium environment.

    The observation is the true state (float32); the reward is minus the stage cost;
    an episode terminates on success or collision and is truncated on timeout.
    `reset(seed=S)` gives the map of `tmppi run --seed S`.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str = "nav2d",
        moving_obstacles: int = 0,
        predict_motion: bool = False,
        track: str | None = None,
        track_scale: float | None = None,
        heading_indicator: bool = False,
    ) -> None:
        self.core = _tmppi.Env(
            task,
            0,
            moving_obstacles,
            predict_motion,
            None if track is None else str(track),
            track_scale,
            heading_indicator,
        )
        self.task = task
        self.map_seed = 0
        lower, upper = self.core.bounds
        self.control_lower = np.asarray(lower, dtype=np.float32)
        self.control_upper = np.asarray(upper, dtype=np.float32)
        self.state_dim = len(self.core.state_names)
        self.control_dim = len(self.core.control_names)
        if _gym is not None:
            from gymnasium import spaces

            # Bounds may be infinite (an unbounded control): the space says so.
            self.action_space = spaces.Box(self.control_lower, self.control_upper, dtype=np.float32)
            self.observation_space = spaces.Box(
                -np.inf, np.inf, shape=(self.state_dim,), dtype=np.float32
            )

    @property
    def state(self) -> np.ndarray:
        """The true state, (n,)."""
        return _floats(self.core.state(), (self.state_dim,))

    @property
    def state_names(self) -> list[str]:
        return self.core.state_names

    @property
    def control_names(self) -> list[str]:
        return self.core.control_names

    @property
    def obstacles(self) -> np.ndarray:
        """The obstacle centres now, (N, 2)."""
        centres, _, _ = self.core.obstacles()
        return _floats(centres, (-1, 2))

    @property
    def obstacle_radius(self) -> float:
        return self.core.obstacles()[1]

    def features(self, layout: str = "study") -> np.ndarray:
        """The feature vector the learned warm start sees (`study` or `robot-frame`)."""
        return _floats(self.core.features(layout), (-1,))

    def _info(self) -> dict[str, Any]:
        return {"steps": self.core.steps, "map_seed": self.map_seed}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts the episode of map `seed` (a random map from the env's generator
        without one); returns (observation, info)."""
        if seed is not None and (not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed {seed!r}: map seeds are whole numbers >= 0")
        if _gym is not None:
            super().reset(seed=seed)
        if seed is None:
            rng = self.np_random if _gym is not None else np.random.default_rng()
            seed = int(rng.integers(0, 2**62))
        self.map_seed = int(seed)
        self.core.reset(self.map_seed)
        return self.state, self._info()

    def step(self, action):
        """Applies `action` (clamped to the bounds) for one step; returns (observation,
        reward = -stage cost, terminated, truncated, info)."""
        cost, progress = self.core.step(_vector(action, self.control_dim, "action"))
        info = self._info()
        info.update(progress=progress, stage_cost=cost)
        terminated = progress in ("success", "collision")
        truncated = progress == "timeout"
        return self.state, -float(cost), terminated, truncated, info


def make(task: str = "nav2d", **options: Any) -> TaskEnv:
    """The task `task` (one of `tmppi.tasks()`) as a gymnasium environment.

    Options: moving_obstacles, predict_motion, track (a track file, racing),
    track_scale, heading_indicator (racing)."""
    return TaskEnv(task, **options)


def _core(env: Any) -> Any:
    core = getattr(env, "core", env)
    if not isinstance(core, _tmppi.Env):
        raise TypeError(f"expected an env of tmppi.make, not {type(env).__name__}")
    return core


_LEARNED = {
    ("study", "replace"): "TransformerMPPI",
    ("study", "candidate"): "TransformerMPPI+candidate",
    ("teacher", "replace"): "Teacher-TMPPI",
    ("teacher", "candidate"): "Teacher-TMPPI+candidate",
}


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
        if noise_std is not None:
            changes["noise_sigma"] = [float(s) for s in np.atleast_1d(noise_std)]
        changes["threads"] = threads
        changes["record_rollouts"] = bool(record_rollouts)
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
            json.dumps(changes),
            None if model is None else model.core,
        )
        self.config = json.loads(self.core.config)
        self.method = self.core.method
        self._env = env
        self._env_core = _core(env)

    def reset(self, seed: int) -> None:
        """Forgets the plan and reseeds the noise (as `tmppi run --seed` does)."""
        self.core.reset(seed)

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


@dataclass
class Episode:
    """A whole episode: how it ended, its steps and cost, the planning time of each
    step (ms), the states ((T + 1, n): the first, then after every step) and the
    controls applied ((T, m))."""

    termination: str
    steps: int
    cost: float
    planning_ms: np.ndarray
    states: np.ndarray
    controls: np.ndarray

    @property
    def success(self) -> bool:
        return self.termination == "success"


def run_episode(env: Any, planner: Planner, seed: int | None = None) -> Episode:
    """Runs an episode to its end, the whole closed loop in Rust (the GIL released).

    With `seed`, the env is reset to map `seed` and the planner's noise is seeded with
    it, as `tmppi run --seed` does; without, the episode goes on from where the env is
    (it must not have stepped) with the planner as it is. Ctrl-C stops it within 50 ms
    with `KeyboardInterrupt`; the env is left mid-episode (run it again with a seed)."""
    core = _core(env)
    if seed is not None:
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
    `terminal_state_cost(x) -> (K,)` sees the last states. `noise_sigma` is the noise
    **covariance** (m, m), as in pytorch_mppi; it must be diagonal (tmppi draws
    independent noise per control). `lambda_` is the temperature. As pytorch_mppi does,
    `command` shifts the plan by one step first (appending `u_init`, zeros by default)
    and adds the control cost lambda * U^T Sigma^-1 eps to every sample.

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
        **config: Any,
    ) -> None:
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
        if u_init is not None:
            settings["u_init"] = [float(v) for v in np.broadcast_to(np.asarray(u_init, np.float64), (m,))]
        settings.update(config)
        self.core = _tmppi.CallbackPlanner(json.dumps(settings), int(nx), lower, upper)
        self.config = json.loads(self.core.config)
        self.nx, self.nu = int(nx), m
        self.K, self.T = self.config["samples"], self.config["horizon"]
        self._callbacks = _Callbacks(
            dynamics, running_cost, terminal_state_cost, step_dependent_dynamics, self.K, self.nx, m
        )
        self.seed = seed
        self.core.reset(seed)

    def command(self, state) -> np.ndarray:
        """Shifts the plan, plans from `state` (nx,) and returns the first control (m,)."""
        u = self.core.command(_vector(state, self.nx, "state"), self._callbacks)
        return np.frombuffer(bytearray(u), dtype=np.float32)

    def reset(self, seed: int | None = None) -> None:
        """Forgets the plan (zeros) and reseeds the noise (the same seed without one)."""
        self.seed = self.seed if seed is None else seed
        self.core.reset(self.seed)

    @property
    def U(self) -> np.ndarray:
        """The current plan, (T, m)."""
        return _floats(self.core.plan(), (self.T, self.nu))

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


class Dataset:
    """A finished dataset of `tmppi collect`; every file is checked on opening."""

    def __init__(self, core: Any) -> None:
        self.core = core
        n, k, f, h, m = core.shape
        self.features = _floats(core.features(), (n, k, f))
        self.plans = _floats(core.plans(), (n, h, m))
        self.map_seed = np.asarray(core.map_seed, dtype=np.int64)
        self.step = np.asarray(core.step, dtype=np.int64)
        self.manifest = json.loads(core.manifest)
        self.path: pathlib.Path | None = None

    @staticmethod
    def open(path: Any) -> "Dataset":
        ds = Dataset(_tmppi.Dataset.open(str(path)))
        ds.path = pathlib.Path(path)
        return ds

    def __len__(self) -> int:
        return len(self.step)

    def split(self, validation: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """Training and validation indices, split by map as `tmppi train` splits."""
        train, val = self.core.split(validation)
        return np.asarray(train, dtype=np.int64), np.asarray(val, dtype=np.int64)


class Model:
    """A trained model of `tmppi train`; every file is checked on loading."""

    def __init__(self, core: Any) -> None:
        self.core = core
        self.history, self.feature_dim, self.horizon, self.control_dim = core.shape
        self.labels = core.labels
        self.features = core.features
        self.task = core.task
        self.card = json.loads(core.card)
        self.path: pathlib.Path | None = None

    @staticmethod
    def load(path: Any) -> "Model":
        model = Model(_tmppi.Model.load(str(path)))
        model.path = pathlib.Path(path)
        return model

    def predict(self, window: Any) -> np.ndarray:
        """The plan (H, m) for a window of feature vectors (k, F), oldest first:
        normalise, predict, map back and clamp to the bounds, as the planner does."""
        w = np.asarray(window, dtype=np.float32)
        if w.shape != (self.history, self.feature_dim):
            raise ValueError(
                f"window must have shape ({self.history}, {self.feature_dim}), not {w.shape}"
            )
        plan = self.core.predict(np.ascontiguousarray(w).tobytes())
        return _floats(plan, (self.horizon, self.control_dim))


class Evaluation:
    """A finished folder of `tmppi eval`: `report` (report.md), `episodes` (every
    episode, from episodes.csv), and every other CSV by name with `table`."""

    def __init__(self, path: Any) -> None:
        self.path = pathlib.Path(path)
        self.report = (self.path / "report.md").read_text()
        self.episodes = self.table("episodes")

    def table(self, name: str) -> list[dict[str, str]]:
        """The rows of NAME.csv (e.g. `paired`, `front`, `predicted_vs_mppi`), as
        written: one dict of strings per row."""
        with open(self.path / f"{name}.csv", newline="") as f:
            return list(csv.DictReader(f))


def _folder(path: Any) -> Any:
    """A folder argument as the bindings take it: a Dataset's or Model's own path, or
    the path given (None stays None)."""
    return path.path if isinstance(path, (Dataset, Model)) else path


def collect(
    task: str,
    *,
    out: Any = None,
    profile: Any = "quick",
    maps: int | None = None,
    samples: int | None = None,
    teacher: bool = False,
) -> Dataset:
    """`tmppi collect`: MPPI on the profile's training maps, recording the feature
    history and plan of every step, into `out` (default runs/data-TASK-PROFILE). An
    unfinished folder resumes; a finished one is verified and returned. Ctrl-C stops it
    at the next map, ready to resume. Returns the dataset, opened and verified."""
    path = _tmppi.collect(task, out=out, profile=str(profile), maps=maps, samples=samples,
                          teacher=teacher)
    return Dataset.open(path)


def train(
    data: Any,
    *,
    out: Any = None,
    profile: Any = "quick",
    epochs: int | None = None,
) -> Model:
    """`tmppi train` on a dataset folder (or several, a list, as DAgger rounds), into
    `out` (default runs/model-TASK-PROFILE). An unfinished folder resumes from its last
    epoch; Ctrl-C stops it at the next batch. Returns the model, loaded and verified."""
    folders = data if isinstance(data, (list, tuple)) else [data]
    path = _tmppi.train([_folder(d) for d in folders], out=out, profile=str(profile),
                        epochs=epochs)
    return Model.load(path)


def evaluate(
    task: str,
    model: Any,
    *,
    out: Any = None,
    profile: Any = "quick",
    teacher_model: Any = None,
    episodes: int | None = None,
    samples: list[int] | None = None,
    moving: list[int] | None = None,
    first_seed: int | None = None,
    track: Any = None,
    track_scale: float | None = None,
) -> Evaluation:
    """`tmppi eval`: every method on the same held-out maps, the compute-matched
    baselines, the CSVs, pictures and report, into `out` (default
    runs/eval-TASK-PROFILE). A finished folder of the same evaluation is verified and
    returned; Ctrl-C stops it at the next episode. Returns the evaluation."""
    path = _tmppi.evaluate(task, _folder(model), out=out, profile=str(profile),
                           teacher_model=_folder(teacher_model), episodes=episodes,
                           samples=samples, moving=moving, first_seed=first_seed,
                           track=track, track_scale=track_scale)
    return Evaluation(path)
