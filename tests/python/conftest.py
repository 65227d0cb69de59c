"""What the Python tests share: the `tmppi` binary that `cargo test --release` built
beside the module, and a tiny dataset and models made with it."""

import csv
import os
import pathlib
import subprocess

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

# Every stage of navigation in seconds (the Rust end-to-end tests' tiny profile).
TINY_PROFILE = """
name = "tiny"

[nav2d.collect]
maps = 3
samples = 16
maps_per_shard = 2

[nav2d.train]
d_model = 16
heads = 2
encoder_layers = 1
decoder_layers = 1
feed_forward = 32
dropout = 0.1
batch_size = 64
learning_rate = 1e-3
epochs = 2
patience = 5
seed = 0
huber_delta = 1.0

[nav2d.eval]
episodes = 2
samples = [16, 32]
moving_obstacles = [0, 3]

[nav2d.teacher.collect]
maps = 3
samples = 16
maps_per_shard = 2
features = "robot-frame"

[nav2d.teacher.collect.teacher]
samples = 64
iterations = 2
temperature = 1.0
repeat_every = 4

[nav2d.teacher.train]
architecture = "mlp"
d_model = 16
heads = 2
encoder_layers = 1
decoder_layers = 1
feed_forward = 32
dropout = 0.0
batch_size = 64
learning_rate = 1e-3
epochs = 2
patience = 5
seed = 0
huber_delta = 0.0
"""


@pytest.fixture(scope="session")
def tmppi_bin() -> pathlib.Path:
    """The binary of this checkout (TMPPI_BIN, or target/release/tmppi)."""
    path = pathlib.Path(os.environ.get("TMPPI_BIN", ROOT / "target" / "release" / "tmppi"))
    assert path.is_file(), f"{path} is missing: build it with `cargo build --release` first"
    return path


def cli(tmppi_bin, *args):
    """Runs the binary; a failure shows its stderr."""
    r = subprocess.run([str(tmppi_bin), *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, f"tmppi {' '.join(map(str, args))} failed:\n{r.stderr}"
    return r


def read_trajectory(folder: pathlib.Path, n: int) -> np.ndarray:
    """The states of `tmppi run`'s trajectory.csv, (T + 1, n), as float32."""
    with open(folder / "trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))[1:]
    return np.array([[np.float32(v) for v in row[1 : 1 + n]] for row in rows], dtype=np.float32)


@pytest.fixture(scope="session")
def tiny(tmp_path_factory, tmppi_bin):
    """A tiny navigation dataset, the study's model and the teacher's model on it."""
    root = tmp_path_factory.mktemp("tiny")
    profile = root / "tiny.toml"
    profile.write_text(TINY_PROFILE)
    data, model = root / "data", root / "model"
    teacher_data, teacher_model = root / "data-teacher", root / "model-teacher"
    cli(tmppi_bin, "collect", "--task", "nav2d", "--profile", profile, "--out", data)
    cli(tmppi_bin, "train", "--data", data, "--profile", profile, "--out", model)
    cli(tmppi_bin, "collect", "--task", "nav2d", "--profile", profile, "--teacher", "--out", teacher_data)
    cli(tmppi_bin, "train", "--data", teacher_data, "--profile", profile, "--out", teacher_model)
    return {"data": data, "model": model, "teacher_data": teacher_data, "teacher_model": teacher_model}
