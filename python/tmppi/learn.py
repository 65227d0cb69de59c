"""Datasets, models and evaluations: `collect`, `train` and `evaluate` (the commands
`tmppi collect`, `tmppi train` and `tmppi eval`) and what they make."""

from __future__ import annotations

import csv
import io
import json
import os
import pathlib
from typing import Any

import numpy as np

from . import _args, _tmppi
from . import task as _task
from ._arrays import _floats
from ._files import read_text
from .task import Task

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
        ds = Dataset(_tmppi.Dataset.open(_args.path(path, "path")))
        ds.path = pathlib.Path(path)
        return ds

    def __len__(self) -> int:
        return len(self.step)

    def split(self, validation: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """Training and validation indices, split by map as `tmppi train` splits."""
        train, val = self.core.split(_args.number(validation, "validation", minimum=0.0))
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
    def load(path: Any, task: Any = None) -> "Model":
        """The model in `path`, every file checked. Its predictions are clamped to its
        task's control bounds: `task`'s (a tmppi.Task) when given, else a registered
        task's or, for a tmppi.Task's model, those its dataset recorded."""
        bounds = None
        if task is not None:
            if not isinstance(task, Task):
                raise TypeError(f"task must be a tmppi.Task, not {type(task).__name__}")
            bounds = ([float(v) for v in task.u_min], [float(v) for v in task.u_max])
        model = Model(_tmppi.Model.load(_args.path(path, "path"), bounds))
        if task is not None and model.task != task.name:
            raise ValueError(f"task: {path} is a model of the task {model.task!r}, not of "
                             f"{task.name!r}")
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
    episode, from episodes.csv), and every other CSV by name with `table`. Each file is
    read bounded (`tmppi._files`): one that is not a regular file, or is larger than
    256 MiB, is a ValueError naming it."""

    def __init__(self, path: Any) -> None:
        self.path = pathlib.Path(_args.path(path, "path"))
        self.report = read_text(self.path / "report.md")
        self.episodes = self.table("episodes")

    def table(self, name: str, *, strings: bool = False) -> list[dict[str, Any]]:
        """The rows of NAME.csv (e.g. `by_samples`, `paired`, `front`,
        `predicted_vs_mppi`): one dict per row, the values typed by column. A column
        whose cells are all whole numbers gives ints (seeds, counts), one of numbers
        floats (`NaN` included), one of `true`/`false` bools, any other strings (method
        names, verdicts); an empty cell is None. `strings=True` gives the text as
        written instead."""
        _args.text(name, "name")
        strings = _args.flag(strings, "strings")
        if not name or name in (".", "..") or any(sep in name for sep in ("/", "\\", os.sep)):
            raise ValueError(f"name: a table's name (a CSV of the folder, without .csv), "
                             f"not {name!r}")
        text = read_text(self.path / f"{name}.csv")
        rows = list(csv.DictReader(io.StringIO(text, newline="")))
        if strings or not rows:
            return rows
        kinds = {column: _column_type([row[column] for row in rows]) for column in rows[0]}
        return [{column: None if text == "" else kinds[column](text)
                 for column, text in row.items()} for row in rows]


def _is(kind: Any, text: str) -> bool:
    try:
        kind(text)
    except ValueError:
        return False
    return True


def _bool(text: str) -> bool:
    if text not in ("true", "false"):
        raise ValueError(text)
    return text == "true"


def _column_type(cells: list[str]) -> Any:
    """What a CSV column's text is read as: int, float or bool where every non-empty
    cell is one (ints before floats: `3` and `2.5` together are floats), else str."""
    filled = [c for c in cells if c != ""]
    for kind in (int, float, _bool):
        if filled and all(_is(kind, c) for c in filled):
            return kind
    return str


def _folder(path: Any) -> Any:
    """A folder argument as the bindings take it: a Dataset's or Model's own path, or
    the path given (None stays None)."""
    return path.path if isinstance(path, (Dataset, Model)) else path


def _settings(task: Any, profile: Any, what: str, **overrides: Any) -> tuple[Any, str, Any]:
    """The task, profile name and settings (JSON) a job's binding takes: a registered
    task's name with its profile (`quick` unless given), or a tmppi.Task (its core) with
    its settings made from the keyword arguments (`tmppi.task.section`)."""
    if isinstance(task, Task):
        if profile is not None:
            raise ValueError(f"profile: the task {task.name!r} is a tmppi.Task: its settings are "
                             f"{what}'s keyword arguments, not a profile (profiles name the "
                             "registered tasks)")
        given = {k: v for k, v in overrides.items() if v is not None}
        return task.core, _task.PROFILE, _args.dumps(task.section(**given))
    unused = sorted(k for k, v in overrides.items() if v is not None)
    if unused:
        raise ValueError(f"{unused[0]}: only a tmppi.Task takes it; a registered task's settings "
                         "are its profile's")
    return task, "quick" if profile is None else _args.path(profile, "profile"), None


def collect(
    task: Any,
    *,
    out: Any = None,
    profile: Any = None,
    maps: int | None = None,
    samples: int | None = None,
    teacher: bool = False,
    teacher_samples: int | None = None,
    teacher_iterations: int | None = None,
    track: Any = None,
    track_scale: float | None = None,
) -> Dataset:
    """`tmppi collect`: MPPI on the training maps (seeds 100000, 100001, …), recording the
    feature history and plan of every step, into `out` (default
    runs/data-TASK-PROFILE). `task` is a registered task's name, with its `profile`
    (`quick` unless given), or a `tmppi.Task`, whose settings are the keyword arguments
    (40 maps at the task's K unless given; `teacher=True`: its states labelled by a
    teacher at K = `teacher_samples`, 4 × K unless given, with `teacher_iterations`, 2
    unless given). Racing: `track`, a track file or a list of them (map i on track i
    mod n), each on a map fitted to it at the smallest scale its tightest corner fits
    (`track_scale` overrides it for a single file). An unfinished folder resumes; a
    finished one is verified and returned; a folder of another task's programs is
    refused. Ctrl-C stops it within
    half a second (at the next step), ready to resume. Returns the dataset, opened and
    verified."""
    maps = _args.optional(_args.count, maps, "maps")
    samples = _args.optional(_args.count, samples, "samples")
    teacher = _args.flag(teacher, "teacher")
    teacher_samples = _args.optional(_args.count, teacher_samples, "teacher_samples")
    teacher_iterations = _args.optional(_args.count, teacher_iterations, "teacher_iterations")
    track = _args.optional(_args.paths, track, "track") or []
    track_scale = _args.optional(_args.number, track_scale, "track_scale", positive=True)
    core, profile, section = _settings(task, profile, "collect", teacher_samples=teacher_samples,
                                       teacher_iterations=teacher_iterations)
    path = _tmppi.collect(core, out=_args.optional(_args.path, out, "out"), profile=profile,
                          maps=maps, samples=samples, teacher=teacher, track=track,
                          track_scale=track_scale, section=section)
    return Dataset.open(path)


def train(
    data: Any,
    *,
    out: Any = None,
    profile: Any = None,
    epochs: int | None = None,
    architecture: str | None = None,
) -> Model:
    """`tmppi train` on a dataset folder (or several, a list, as DAgger rounds), into
    `out` (default runs/model-TASK-PROFILE). `architecture` is `"mlp"` (a one-pass
    network) or `"transformer"` (the study's), the profile's unless given. The settings
    are the profile's (`quick` unless given); a dataset of a tmppi.Task takes no profile:
    its model is the one-pass MLP of two hidden layers of 128, trained with L1, for at
    most `epochs` (60 unless given). An unfinished folder resumes from its last epoch;
    Ctrl-C stops it within half a second (at the next batch, or step of a validation
    pass), ready to resume. Returns the model, loaded and verified."""
    many = isinstance(data, (list, tuple))
    folders = [_args.path(_folder(d), f"data[{i}]" if many else "data")
               for i, d in enumerate(data if many else [data])]
    epochs = _args.optional(_args.count, epochs, "epochs")
    architecture = _args.optional(_args.text, architecture, "architecture")
    section = None
    manifest_path = pathlib.Path(folders[0]) / "manifest.json" if folders else None
    # Read bounded here first: the check below reads it too.
    manifest = (read_text(manifest_path) if manifest_path is not None
                and os.path.exists(manifest_path) else None)
    if manifest is not None and _tmppi.is_program_dataset(folders[0]):
        if profile is not None:
            raise ValueError("profile: the dataset is of a tmppi.Task: its settings are train's "
                             "keyword arguments (epochs, architecture), not a profile")
        mppi = json.loads(manifest)["mppi"]
        section = _args.dumps(_task.section(int(mppi["samples"]), float(mppi["temperature"]),
                                            architecture=architecture))
        profile = _task.PROFILE
    path = _tmppi.train(folders, out=_args.optional(_args.path, out, "out"),
                        profile="quick" if profile is None else _args.path(profile, "profile"),
                        epochs=epochs, architecture=architecture, section=section)
    return Model.load(path)


def evaluate(
    task: Any,
    model: Any,
    *,
    out: Any = None,
    profile: Any = None,
    teacher_model: Any = None,
    episodes: int | None = None,
    samples: list[int] | None = None,
    moving: list[int] | None = None,
    first_seed: int | None = None,
    track: Any = None,
    track_scale: float | None = None,
    front_samples: list[int] | None = None,
    baseline_ladder: list[int] | None = None,
) -> Evaluation:
    """`tmppi eval`: every method on the same held-out maps, the compute-matched
    baselines, the CSVs, pictures and report, into `out` (default
    runs/eval-TASK-PROFILE). `task` is a registered task's name, with its `profile`
    (`quick` unless given), or a `tmppi.Task`, whose settings are the keyword arguments
    (100 held-out starts from seed 1000000 at K = 50, 100, 200 and 500 unless given; the
    cost-time front adds every method at K = `front_samples`, 10 and 20 unless given,
    and MPPI and MPPI+shift at `baseline_ladder`). A model of another task, or of this
    task's programs before they changed, is refused, naming both. A finished folder of
    the same evaluation is verified and returned; Ctrl-C stops it within half a second
    (at the next step of an episode or of a timing, or the next picture). Returns the
    evaluation."""
    episodes = _args.optional(_args.count, episodes, "episodes")
    samples = _args.optional(_args.integers, samples, "samples", empty=False)
    moving = _args.optional(_args.integers, moving, "moving", minimum=0, empty=False)
    first_seed = _args.optional(_args.seed, first_seed, "first_seed")
    track = _args.optional(_args.paths, track, "track") or []
    track_scale = _args.optional(_args.number, track_scale, "track_scale", positive=True)
    front_samples = _args.optional(_args.integers, front_samples, "front_samples")
    baseline_ladder = _args.optional(_args.integers, baseline_ladder, "baseline_ladder")
    core, profile, section = _settings(task, profile, "evaluate", front_samples=front_samples,
                                       baseline_ladder=baseline_ladder)
    path = _tmppi.evaluate(core, _args.path(_folder(model), "model"),
                           out=_args.optional(_args.path, out, "out"), profile=profile,
                           teacher_model=_args.optional(_args.path, _folder(teacher_model),
                                                        "teacher_model"),
                           episodes=episodes, samples=samples, moving=moving,
                           first_seed=first_seed, track=track, track_scale=track_scale,
                           section=section)
    return Evaluation(path)
