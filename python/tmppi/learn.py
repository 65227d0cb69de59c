"""Datasets, models and evaluations: `collect`, `train` and `evaluate` (the commands
`tmppi collect`, `tmppi train` and `tmppi eval`) and what they make."""

from __future__ import annotations

import csv
import json
import pathlib
from typing import Any

import numpy as np

from . import _tmppi
from ._arrays import _floats

__all__ = ["Dataset", "Model", "Evaluation", "collect", "train", "evaluate"]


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
