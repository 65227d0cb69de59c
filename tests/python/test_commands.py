"""`tmppi.collect`, `train` and `evaluate`: the binary's commands in-process, with its
files and guarantees."""

import csv
import os
import signal
import threading
import time

import numpy as np
import pytest

import tmppi
from conftest import tiny_profile


@pytest.fixture
def profile(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(tiny_profile())
    return path


def test_collect_and_train_make_what_the_binary_makes(tiny, profile, tmp_path):
    ds = tmppi.collect("nav2d", out=tmp_path / "data", profile=profile)
    cli = tmppi.Dataset.open(tiny["data"])
    assert ds.path == tmp_path / "data"
    assert ds.features.tobytes() == cli.features.tobytes()
    assert ds.plans.tobytes() == cli.plans.tobytes()
    # A finished folder is verified and returned, not collected again.
    again = tmppi.collect("nav2d", out=tmp_path / "data", profile=profile)
    assert again.plans.tobytes() == ds.plans.tobytes()
    model = tmppi.train(ds, out=tmp_path / "model", profile=profile)
    reference = tmppi.Model.load(tiny["model"])
    for window in ds.features[:5]:
        assert model.predict(window).tobytes() == reference.predict(window).tobytes()


def test_the_prediction_of_an_evaluation_is_the_models(tiny, profile, tmp_path):
    ev = tmppi.evaluate(
        "nav2d", tiny["model"], teacher_model=tiny["teacher_model"], out=tmp_path / "eval",
        profile=profile,
    )
    assert "MPPI" in ev.report and {r["method"] for r in ev.episodes} >= {"MPPI", "TransformerMPPI"}
    # The tables come typed: numbers as numbers, flags as bools.
    episode = ev.episodes[0]
    assert type(episode["seed"]) is int and type(episode["cost"]) is float
    assert type(episode["success"]) is bool
    for row in ev.table("by_samples"):
        assert type(row["samples"]) is int and type(row["success_rate"]) is float
    # The evaluation's prediction is the teacher's (it has one), for the window it wrote.
    teacher = tmppi.Model.load(tiny["teacher_model"])
    window = np.zeros((teacher.history, teacher.feature_dim), dtype=np.float32)
    for row in ev.table("predicted_input"):
        window[int(row["history_step"]), int(row["feature"])] = np.float32(row["value"])
    plan = teacher.predict(window)
    rows = ev.table("predicted_vs_mppi")
    assert len(rows) == plan.size
    for row in rows:
        assert plan[int(row["horizon_step"]), int(row["control"])] == np.float32(row["predicted"])


def test_bad_arguments_are_value_errors_naming_them(tiny, profile, tmp_path):
    errors = []
    with pytest.raises(ValueError, match="nav3d") as e:
        tmppi.collect("nav3d", out=tmp_path / "x")
    errors.append(e)
    with pytest.raises(ValueError, match="maps") as e:
        tmppi.collect("nav2d", out=tmp_path / "x", maps=0)
    errors.append(e)
    with pytest.raises(ValueError, match="samples") as e:
        tmppi.evaluate("nav2d", tiny["model"], out=tmp_path / "e", profile=profile, samples=[])
    errors.append(e)
    with pytest.raises(ValueError, match="nothing"):
        tmppi.train(tmp_path / "nothing", out=tmp_path / "m")
    # No command line is parsed: no flag or usage text in the messages.
    for e in errors:
        assert "--" not in str(e.value) and "help" not in str(e.value), str(e.value)
    # A dataset folder is not an evaluation's.
    with pytest.raises(ValueError, match="dataset"):
        tmppi.evaluate("nav2d", tiny["model"], out=tiny["data"], profile=profile)
    assert tmppi.Dataset.open(tiny["data"]).plans.size > 0


def test_ctrl_c_stops_training_and_the_same_call_resumes_it_exactly(profile, tmp_path, ctrl_c):
    text = profile.read_text().replace("epochs = 2\npatience = 5", "epochs = 100\npatience = 1000", 1)
    profile.write_text(text)
    ds = tmppi.collect("nav2d", out=tmp_path / "data", profile=profile)
    model = tmp_path / "model"

    def interrupt_after_the_first_epoch():
        # On the training's own progress, not a fixed delay: a fast machine trains the
        # tiny model whole in less than any delay chosen here.
        deadline = time.monotonic() + 60
        while not list(model.glob("checkpoint-*")) and time.monotonic() < deadline:
            time.sleep(0.001)
        os.kill(os.getpid(), signal.SIGINT)

    watcher = threading.Thread(target=interrupt_after_the_first_epoch, daemon=True)
    started = time.monotonic()
    watcher.start()
    with pytest.raises(KeyboardInterrupt):
        tmppi.train(ds, out=model, profile=profile)
    assert time.monotonic() - started < 3.0, "it stopped at the next batch, not at the end"
    watcher.join()
    with pytest.raises(ValueError):  # unfinished: no model yet
        tmppi.Model.load(model)
    resumed = tmppi.train(ds, out=model, profile=profile)
    whole = tmppi.train(ds, out=tmp_path / "whole", profile=profile)
    assert resumed.card["epochs_run"] == whole.card["epochs_run"] == 100
    for window in ds.features[:5]:
        assert resumed.predict(window).tobytes() == whole.predict(window).tobytes()


def _circle_track(path, radius=20.0):
    """A circle as a track CSV (raced at scale 0.15: 2.9 m over its 20 m radius)."""
    rows = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"]
    for i in range(120):
        a = 2 * np.pi * i / 120
        rows.append(f"{radius * np.cos(a)},{radius * np.sin(a)},2.6,2.6")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_collect_races_a_set_of_track_files_each_at_its_fitted_scale(tmp_path):
    racing = tmp_path / "racing.toml"
    racing.write_text(tiny_profile().replace("[nav2d.", "[racing."))
    a = _circle_track(tmp_path / "a.csv")
    b = _circle_track(tmp_path / "b.csv", radius=30.0)
    ds = tmppi.collect("racing", out=tmp_path / "data", profile=racing, maps=2, samples=8,
                       track=[a, b])
    tracks = ds.manifest["task_config"]["track"]
    assert [t["source"] for t in tracks] == [str(a), str(b)]
    assert [round(t["scale"], 3) for t in tracks] == [0.15, 0.097]
    assert {t["scale_rule"] for t in tracks} == {"fitted"}
    with pytest.raises(Exception, match="track_scale.*single track"):
        tmppi.collect("racing", out=tmp_path / "other", profile=racing, maps=2, samples=8,
                      track=[a, b], track_scale=1.0)
    with pytest.raises(ValueError, match=r"^track: expected at least one path"):
        tmppi.collect("racing", out=tmp_path / "other", profile=racing, track=[])
