"""Ctrl-C within half a second: a SIGINT at several points of `tmppi.train` and
`tmppi.evaluate` raises KeyboardInterrupt within 0.5 s of the signal, and the same call
then finishes what an uninterrupted call makes (the same bytes, but for the timings).

The points are found on the call's own progress, not by fixed delays alone (a fast
machine finishes a phase in less than any delay chosen here): its files (a checkpoint,
the training state saying finished, a picture) and the thread the evaluation's timings
run on (named `tmppi-timing` while they run). The model is small but not tiny
(d_model = 128), so that the phases that used to ignore Ctrl-C (the validation pass
after the last epoch, the timings of the cost-time front) last longer than the 0.5 s
allowed."""

import csv
import json
import os
import pathlib
import signal
import threading
import time

import pytest

import tmppi
from conftest import tiny_profile

#: The longest a Ctrl-C may take to answer (s).
LIMIT = 0.5


def small_profile() -> str:
    """The tiny profile with a wider study model (the teacher's is not used)."""
    text = tiny_profile()
    tiny_model = ("d_model = 16\nheads = 2\nencoder_layers = 1\ndecoder_layers = 1\n"
                  "feed_forward = 32")
    assert tiny_model in text
    return text.replace(tiny_model, tiny_model.replace("d_model = 16", "d_model = 128")
                        .replace("heads = 2", "heads = 4")
                        .replace("feed_forward = 32", "feed_forward = 256"), 1)


def timing_thread_runs() -> bool:
    for task in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{task}/comm") as f:
                if f.read().strip() == "tmppi-timing":
                    return True
        except OSError:  # the thread ended meanwhile
            pass
    return False


def has_picture(folder: pathlib.Path) -> bool:
    """A picture of the folder, written or being written (its temporary file)."""
    try:
        return any(".png" in f.name or ".svg" in f.name for f in folder.iterdir())
    except FileNotFoundError:
        return False


def training_finished(folder: pathlib.Path) -> bool:
    """The last epoch's state is written: what runs now is the end of training."""
    try:
        return json.loads((folder / "train_state.json").read_text())["finished"]
    except (OSError, ValueError, KeyError):
        return False


def interrupt(call, when, *, delay=0.0):
    """Runs `call()` and sends SIGINT `delay` seconds after `when()` first holds;
    returns (the seconds from the signal to KeyboardInterrupt, whether the call itself
    raised it rather than returning before it)."""
    done, sent = threading.Event(), {}

    def watch():
        while not when() and not done.is_set():
            time.sleep(0.002)
        if done.is_set() and not when():
            return
        time.sleep(delay)
        sent["at"] = time.monotonic()
        os.kill(os.getpid(), signal.SIGINT)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    inside = False
    try:
        try:
            call()
        except KeyboardInterrupt:
            inside = True
            raise
        # It returned first: the signal, if sent, is raised at the next bytecode; a
        # sleep ends early when a handler raises.
        done.set()
        watcher.join()
        if "at" not in sent:
            pytest.fail("the point was never reached: the call returned before it")
        time.sleep(2)
        pytest.fail("no KeyboardInterrupt")
    except KeyboardInterrupt:
        caught = time.monotonic()
    done.set()
    watcher.join()
    latency = caught - sent["at"]
    print(f"KeyboardInterrupt {latency:.3f} s after the signal "
          f"({'in the call' if inside else 'after it returned'})")
    return latency, inside


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small profile, its dataset, and the uninterrupted model and evaluation."""
    root = tmp_path_factory.mktemp("interrupts")
    profile = root / "small.toml"
    profile.write_text(small_profile())
    data = tmppi.collect("nav2d", out=root / "data", profile=profile)
    started = time.monotonic()
    tmppi.train(data, out=root / "model", profile=profile)
    train_s = time.monotonic() - started
    started = time.monotonic()
    tmppi.evaluate("nav2d", root / "model", out=root / "eval", profile=profile)
    eval_s = time.monotonic() - started
    return {"profile": profile, "data": data, "model": root / "model", "eval": root / "eval",
            "train_s": train_s, "eval_s": eval_s}


def model_files(folder: pathlib.Path) -> dict:
    """A model folder's files, without what varies between runs: the seconds (the
    history's, the state's, the card's) and the checksums that cover them."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items()
                    if k not in ("seconds", "seconds_per_epoch", "content_sha256", "history.csv")}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    files = {}
    for f in sorted(folder.iterdir()):
        if f.suffix == ".json":
            files[f.name] = strip(json.loads(f.read_text()))
        elif f.name == "history.csv":
            files[f.name] = [line.rsplit(",", 1)[0] for line in f.read_text().splitlines()]
        else:
            files[f.name] = f.read_bytes()
    return files


def evaluation_tables(folder: pathlib.Path) -> dict:
    """An evaluation's CSVs, without the timings: the `*_ms` and `ms_*` columns, and the
    rows of the compute-matched baselines (their K is chosen by timing)."""
    def timing(column):
        return column.endswith("_ms") or column.startswith("ms_")

    tables = {}
    for f in sorted(folder.glob("*.csv")):
        with open(f, newline="") as handle:
            rows = list(csv.DictReader(handle))
        tables[f.name] = [{k: v for k, v in row.items() if not timing(k)} for row in rows
                          if not any("compute-matched" in v for v in row.values())]
    return tables


TRAIN_POINTS = {
    # Between batches and epochs: the first epoch written, the second running.
    "epoch 2": lambda out: lambda: any(out.glob("checkpoint-00001*")),
    # The end of training: the validation pass that decodes step by step, the card.
    "after the last epoch": lambda out: lambda: training_finished(out),
    # The loss pictures, after the card.
    "the pictures": lambda out: lambda: has_picture(out),
}


@pytest.mark.parametrize("point", TRAIN_POINTS)
def test_ctrl_c_stops_training_within_half_a_second_and_it_resumes_exactly(
    small, point, tmp_path, ctrl_c
):
    out = tmp_path / "model"
    latency, _ = interrupt(
        lambda: tmppi.train(small["data"], out=out, profile=small["profile"]),
        TRAIN_POINTS[point](out),
    )
    assert latency < LIMIT, f"{point}: KeyboardInterrupt {latency:.3f} s after the signal"
    resumed = tmppi.train(small["data"], out=out, profile=small["profile"])
    assert resumed.card["epochs_run"] == 2
    assert model_files(out) == model_files(small["model"])
    if point == "the pictures":
        # Stopped once the card is written, a call leaves the model finished but a
        # picture undrawn: the next call draws it (the same bytes), trains nothing.
        (out / "loss.svg").unlink()
        tmppi.train(small["data"], out=out, profile=small["profile"])
        assert model_files(out) == model_files(small["model"])


def test_ctrl_c_at_a_delay_stops_training_within_half_a_second(small, tmp_path, ctrl_c):
    out = tmp_path / "model"
    latency, _ = interrupt(
        lambda: tmppi.train(small["data"], out=out, profile=small["profile"]),
        lambda: True, delay=0.6 * small["train_s"],
    )
    assert latency < LIMIT, f"KeyboardInterrupt {latency:.3f} s after the signal"
    tmppi.train(small["data"], out=out, profile=small["profile"])
    assert model_files(out) == model_files(small["model"])


EVAL_POINTS = {
    # The episodes, before the timings.
    "the episodes": (lambda out: lambda: True, 0.05),
    # The timings of the cost-time front, as they start and later on.
    "the timings": (lambda out: timing_thread_runs, 0.0),
    "the timings, later": (lambda out: timing_thread_runs, 0.25),
    # The pictures, after the episodes.
    "the pictures": (lambda out: lambda: has_picture(out), 0.0),
}


@pytest.mark.parametrize("point", EVAL_POINTS)
def test_ctrl_c_stops_an_evaluation_within_half_a_second_and_it_runs_again_exactly(
    small, point, tmp_path, ctrl_c
):
    out = tmp_path / "eval"
    when, delay = EVAL_POINTS[point]
    latency, inside = interrupt(
        lambda: tmppi.evaluate("nav2d", small["model"], out=out, profile=small["profile"]),
        when(out), delay=delay,
    )
    assert latency < LIMIT, f"{point}: KeyboardInterrupt {latency:.3f} s after the signal"
    if point.startswith("the timings"):
        # Their phase lasts about a second here: the call itself answered.
        assert inside and not (out / "finished.json").exists()
    tmppi.evaluate("nav2d", small["model"], out=out, profile=small["profile"])
    assert evaluation_tables(out) == evaluation_tables(small["eval"])
