"""The tasks as gymnasium environments."""

import numpy as np
import pytest

import tmppi


def test_every_task_is_made_reset_and_stepped():
    for task in tmppi.tasks():
        env = tmppi.make(task)
        obs, info = env.reset(seed=5)
        assert obs.dtype == np.float32 and obs.shape == (env.state_dim,)
        assert info["map_seed"] == 5
        lower, upper = env.control_lower, env.control_upper
        action = np.where(np.isfinite(lower), lower, 0.0) * 0.5 + np.where(np.isfinite(upper), upper, 0.0) * 0.5
        obs2, reward, terminated, truncated, info = env.step(action)
        assert obs2.shape == obs.shape and np.isfinite(reward)
        assert reward == -info["stage_cost"]
        assert info["steps"] == 1 and not truncated
        # The same seed gives the same map and the same first state.
        again, _ = env.reset(seed=5)
        np.testing.assert_array_equal(again, obs)


def test_the_map_of_a_seed_is_the_map_of_tmppi_run(tmppi_bin, tmp_path):
    from conftest import cli, read_trajectory

    cli(tmppi_bin, "run", "--task", "nav2d", "--seed", 7, "--samples", 16, "--out", tmp_path / "run")
    env = tmppi.make("nav2d")
    obs, _ = env.reset(seed=7)
    first = read_trajectory(tmp_path / "run", env.state_dim)[0]
    np.testing.assert_array_equal(obs, first)


def test_the_envs_pass_gymnasiums_check_env():
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    for task in ["nav2d", "racing", "point"]:
        check_env(tmppi.make(task), skip_render_check=True)
    assert isinstance(tmppi.make("nav2d"), gymnasium.Env)


def test_an_episode_ends_and_then_refuses_steps():
    env = tmppi.make("nav2d")
    env.reset(seed=1)
    terminated = truncated = False
    steps = 0
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(np.zeros(env.control_dim))
        steps += 1
    assert steps <= env.core.step_budget
    with pytest.raises(ValueError, match="has ended"):
        env.step(np.zeros(env.control_dim))


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="is not a task"):
        tmppi.make("boat")
    with pytest.raises(ValueError, match="does not apply"):
        tmppi.make("nav2d", track="t.csv")
    with pytest.raises(ValueError, match="track_scale needs a track"):
        tmppi.make("racing", track_scale=2.0)
    with pytest.raises(ValueError, match="no such file|cannot|track"):
        tmppi.make("racing", track="/nonexistent/track.csv")
    env = tmppi.make("nav2d")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match=r"control\[0\] is NaN"):
        env.step([np.nan, 0.0])
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="not a feature layout"):
        env.features("upside-down")
