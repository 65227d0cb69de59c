"""The planner over the built-in tasks, against the binary."""

import numpy as np
import pytest

import tmppi
from conftest import cli, read_trajectory


@pytest.mark.parametrize("task, seed, samples", [("nav2d", 3, 500), ("racing", 2, 10000)])
def test_run_episode_is_tmppi_run_bit_for_bit(tmppi_bin, tmp_path, task, seed, samples):
    cli(tmppi_bin, "run", "--task", task, "--seed", seed, "--samples", samples, "--out", tmp_path / "run")
    env = tmppi.make(task)
    planner = tmppi.Planner(env, samples=samples)
    episode = tmppi.run_episode(env, planner, seed=seed)
    expected = read_trajectory(tmp_path / "run", env.state_dim)
    assert episode.states.shape == expected.shape
    assert episode.states.tobytes() == expected.tobytes()
    assert episode.steps == len(expected) - 1
    assert episode.controls.shape == (episode.steps, env.control_dim)
    assert len(episode.planning_ms) == episode.steps


def test_the_vector_unit_is_the_one_tmppi_bench_reports(tmppi_bin):
    import json
    import platform
    import subprocess
    import sys

    r = cli(tmppi_bin, "bench", "--task", "point", "--steps", 1, "--threads", 1, "--json")
    assert tmppi.vector_unit() == json.loads(r.stdout)["planning"][0]["vector_unit"]
    # The warning, at import (in a fresh interpreter) and on the binary's stderr, is
    # given exactly where the planner is left the slow baseline.
    slow = tmppi.vector_unit() == "baseline" and platform.machine().lower() in ("x86_64", "amd64")
    warning = tmppi._tmppi.slow_baseline_warning()
    imported = subprocess.run(
        [sys.executable, "-W", "always::RuntimeWarning", "-c", "import tmppi"],
        capture_output=True, text=True, check=True,
    )
    if slow:
        assert warning is not None and f"note: {warning}" in r.stderr
        assert warning in imported.stderr and "RuntimeWarning" in imported.stderr
    else:
        assert warning is None and "SSE2 baseline" not in r.stderr
        assert "SSE2 baseline" not in imported.stderr


def test_plans_do_not_depend_on_the_thread_count():
    plans = []
    for threads in [1, 2]:
        env = tmppi.make("nav2d", moving_obstacles=3)
        env.reset(seed=11)
        planner = tmppi.Planner(env, samples=300, threads=threads)
        planner.reset(11)
        for _ in range(5):
            u = planner.command(env)
            env.step(u)
        plans.append(planner.solution["plan"])
    assert plans[0].tobytes() == plans[1].tobytes()


def test_the_solution_costs_weights_and_rollouts():
    env = tmppi.make("nav2d")
    env.reset(seed=1)
    planner = tmppi.Planner(env, samples=64, horizon=10, record_rollouts=True)
    planner.reset(1)
    u = planner.command(env)
    assert u.shape == (2,) and np.all(u >= env.control_lower) and np.all(u <= env.control_upper)
    s = planner.solution
    assert s["plan"].shape == (10, 2) and s["status"] == "planned"
    np.testing.assert_array_equal(s["plan"][0], u)
    assert planner.costs.shape == (64,) and planner.weights.shape == (64,)
    assert abs(float(planner.weights.sum()) - 1.0) < 1e-4
    assert s["min_cost"] == pytest.approx(float(planner.costs.min()))
    assert planner.sampled_states().shape == (64, 10, env.state_dim)
    without = tmppi.Planner(env, samples=64)
    without.reset(1)
    without.command(env)
    with pytest.raises(ValueError, match="record_rollouts"):
        without.sampled_states()
    # On its own pool: one section per iteration (the rollouts, two chunks of 64, each
    # weighed in it), which a helper may or may not have taken part in.
    pooled = tmppi.Planner(env, samples=128, horizon=10, threads=2)
    pooled.reset(1)
    pooled.command(env)
    assert pooled.solution["pool_sections"] == 1
    assert pooled.solution["helped_sections"] in (0, 1)
    assert without.solution["pool_sections"] == 0  # threads=1, the default


def test_bad_planner_settings_are_clear_errors():
    env = tmppi.make("nav2d")
    with pytest.raises(ValueError, match="samples"):
        tmppi.Planner(env, samples=0)
    with pytest.raises(ValueError, match="unknown field `samplez`"):
        tmppi.Planner(env, samplez=10)
    with pytest.raises(ValueError, match="warm_start|variant"):
        tmppi.Planner(env, warm_start="sideways")
    with pytest.raises(ValueError, match="is not a method"):
        tmppi.Planner(env, method="PPO")
    with pytest.raises(ValueError, match="needs the study's model"):
        tmppi.Planner(env, method="TransformerMPPI")
    with pytest.raises(ValueError, match="proposal needs a model"):
        tmppi.Planner(env, proposal="candidate")
    racing = tmppi.make("racing")
    planner = tmppi.Planner(racing, samples=16)
    with pytest.raises(ValueError, match="made for another task"):
        planner.command(env)
    with pytest.raises(TypeError):
        tmppi.Planner(object())


def test_run_episode_refuses_an_env_that_has_stepped():
    env = tmppi.make("point")
    env.reset(seed=0)
    planner = tmppi.Planner(env, samples=32)
    env.step(np.zeros(env.control_dim))
    with pytest.raises(ValueError, match="reset the env first"):
        tmppi.run_episode(env, planner)
    episode = tmppi.run_episode(env, planner, seed=0)
    assert episode.steps > 0


def test_ctrl_c_stops_an_episode_and_leaves_env_and_planner_usable(ctrl_c):
    import os
    import signal
    import threading
    import time

    env = tmppi.make("racing")
    planner = tmppi.Planner(env, samples=5000)
    # Reset outside the timer: building a racing map takes 0.2 s or more, and a signal
    # during the reset would stop the test before the episode had begun.
    env.reset(seed=2)
    planner.reset(2)
    timer = threading.Timer(0.1, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    started = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        tmppi.run_episode(env, planner)
    stopped = time.monotonic() - started
    timer.cancel()
    assert stopped < 0.1 + 0.5, f"stopped {stopped:.2f} s after the start, not within 50 ms of the signal"
    # Mid-episode: going on without a seed is refused; with a seed it is the seed's episode.
    with pytest.raises(ValueError, match="reset"):
        tmppi.run_episode(env, planner)
    again = tmppi.run_episode(env, planner, seed=2)
    other = tmppi.make("racing")
    fresh = tmppi.run_episode(other, tmppi.Planner(other, samples=5000), seed=2)
    assert again.states.tobytes() == fresh.states.tobytes()


def test_the_learned_methods_come_from_the_one_method_table():
    from tmppi.planner import _LEARNED

    assert _LEARNED == {
        ("study", "replace"): "TransformerMPPI",
        ("study", "candidate"): "TransformerMPPI+candidate",
        ("teacher", "replace"): "Teacher-TMPPI",
        ("teacher", "candidate"): "Teacher-TMPPI+candidate",
    }
    table = tmppi._tmppi.method_table()
    assert [name for name, _, _ in table] == tmppi.methods()
    assert len({tuple(colour) for _, _, colour in table}) == len(table), "a colour each"
