"""The study's tasks as gymnasium environments: `make`, `TaskEnv`, and `Episode`, a
whole episode of one (as `tmppi.run_episode` gives it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _args, _tmppi
from ._arrays import _floats, _vector
from ._tmppi import tasks

__all__ = ["make", "TaskEnv", "Episode", "tasks"]

try:  # gymnasium is optional: without it the envs have no spaces, and work the same.
    import gymnasium as _gym

    _EnvBase: Any = _gym.Env
except ImportError:  # pragma: no cover - exercised only without gymnasium
    _gym = None
    _EnvBase = object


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
            _args.text(task, "task"),
            0,
            _args.integer(moving_obstacles, "moving_obstacles"),
            _args.flag(predict_motion, "predict_motion"),
            _args.optional(_args.path, track, "track"),
            _args.optional(_args.number, track_scale, "track_scale", positive=True),
            _args.flag(heading_indicator, "heading_indicator"),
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
        return _floats(self.core.features(_args.text(layout, "layout")), (-1,))

    def _info(self) -> dict[str, Any]:
        return {"steps": self.core.steps, "map_seed": self.map_seed}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts the episode of map `seed` (a random map from the env's generator
        without one); returns (observation, info)."""
        if seed is not None:
            seed = _args.seed(seed)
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
