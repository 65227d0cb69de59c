"""Datasets and models of the binary, from Python."""

import json

import numpy as np
import pytest

import tmppi


def test_a_dataset_opens_with_its_arrays(tiny):
    ds = tmppi.Dataset.open(tiny["data"])
    n = len(ds)
    m = ds.manifest
    assert n > 0 and ds.features.shape == (n, m["history"], m["feature_dim"])
    assert ds.plans.shape == (n, m["horizon"], m["control_dim"])
    assert set(ds.map_seed.tolist()) <= set(m["map_seeds"])
    train, val = ds.split(0.34)
    assert len(train) + len(val) == n and not set(train) & set(val)
    assert np.all(np.isfinite(ds.features)) and np.all(np.isfinite(ds.plans))


def test_a_damaged_dataset_is_refused(tiny, tmp_path):
    import shutil

    copy = tmp_path / "data"
    shutil.copytree(tiny["data"], copy)
    shard = sorted(copy.glob("shard-*"))[0]
    raw = bytearray(shard.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    shard.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="shard|checksum|sha"):
        tmppi.Dataset.open(copy)
    with pytest.raises(ValueError, match="manifest|No such file|cannot"):
        tmppi.Dataset.open(tmp_path / "nothing")


def test_a_model_predicts_within_the_bounds_and_plans(tiny):
    ds = tmppi.Dataset.open(tiny["data"])
    model = tmppi.Model.load(tiny["model"])
    assert model.labels == "study" and model.task == "nav2d"
    plan = model.predict(ds.features[0])
    assert plan.shape == (model.horizon, model.control_dim)
    assert np.array_equal(plan, model.predict(ds.features[0]))
    env = tmppi.make("nav2d")
    assert np.all(plan >= env.control_lower - 1e-6) and np.all(plan <= env.control_upper + 1e-6)
    with pytest.raises(ValueError, match="shape"):
        model.predict(ds.features[0][:-1])
    bad = ds.features[0].copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="is NaN"):
        model.predict(bad)
    for proposal, method in [(None, "TransformerMPPI"), ("candidate", "TransformerMPPI+candidate")]:
        planner = tmppi.Planner(env, samples=32, model=model, proposal=proposal)
        assert planner.method == method
        episode = tmppi.run_episode(env, planner, seed=1_000_000)
        assert episode.steps > 0


def test_the_teacher_model_drives_the_teachers_methods(tiny, tmppi_bin, tmp_path):
    from conftest import cli, read_trajectory

    teacher = tmppi.Model.load(tiny["teacher_model"])
    assert teacher.labels == "teacher" and teacher.features == "robot-frame"
    env = tmppi.make("nav2d")
    planner = tmppi.Planner(env, samples=32, model=teacher, proposal="candidate")
    assert planner.method == "Teacher-TMPPI+candidate"
    episode = tmppi.run_episode(env, planner, seed=1_000_001)
    cli(
        tmppi_bin, "run", "--task", "nav2d", "--seed", 1_000_001, "--samples", 32,
        "--method", "Teacher-TMPPI+candidate", "--teacher-model", tiny["teacher_model"],
        "--out", tmp_path / "run",
    )
    expected = read_trajectory(tmp_path / "run", env.state_dim)
    assert episode.states.tobytes() == expected.tobytes()
    with pytest.raises(ValueError, match="does not use"):
        tmppi.Planner(env, model=teacher, method="TransformerMPPI")


def test_a_damaged_model_is_refused(tiny, tmp_path):
    import shutil

    copy = tmp_path / "model"
    shutil.copytree(tiny["model"], copy)
    card = json.loads((copy / "config.json").read_text())
    card["model"]["d_model"] = 999
    (copy / "config.json").write_text(json.dumps(card))
    with pytest.raises(ValueError):
        tmppi.Model.load(copy)


def test_an_evaluations_tables_are_typed_by_column(tmp_path):
    (tmp_path / "report.md").write_text("# report\n")
    (tmp_path / "episodes.csv").write_text(
        "seed,episode,method,success,steps,cost,note\n"
        "18446744073709551615,0,MPPI,true,150,2180.453,\n"
        "1000001,1,TransformerMPPI,false,90,NaN,x\n"
    )
    (tmp_path / "front.csv").write_text("method,samples,ms_per_step\nMPPI,10,3\nMPPI,20,2.5\n")
    ev = tmppi.Evaluation(tmp_path)
    first, second = ev.episodes
    assert first == {"seed": 2**64 - 1, "episode": 0, "method": "MPPI", "success": True,
                     "steps": 150, "cost": 2180.453, "note": None}
    assert type(first["seed"]) is int and type(first["cost"]) is float
    assert second["success"] is False and np.isnan(second["cost"]) and second["note"] == "x"
    # By column: a whole number among decimals is a float like them.
    assert [type(r["ms_per_step"]) for r in ev.table("front")] == [float, float]
    assert [r["samples"] for r in ev.table("front")] == [10, 20]
    assert ev.table("front", strings=True)[0] == {"method": "MPPI", "samples": "10",
                                                  "ms_per_step": "3"}
