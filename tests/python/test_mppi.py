"""tmppi.MPPI: your own model as numpy callbacks, pytorch_mppi's way."""

import numpy as np
import pytest

import tmppi

DT = np.float32(0.1)


def point_dynamics(x, u):
    """The built-in `point` task's dynamics (crates/tmppi-envs/src/point.rs), in numpy."""
    nxt = np.empty_like(x)
    nxt[:, 0] = x[:, 0] + x[:, 2] * DT
    nxt[:, 1] = x[:, 1] + x[:, 3] * DT
    nxt[:, 2] = x[:, 2] + u[:, 0] * DT
    nxt[:, 3] = x[:, 3] + u[:, 1] * DT
    return nxt


def point_cost(x, u):
    """The `point` task's stage cost, in the same float32 operations."""
    off = ~((np.abs(x[:, 0]) < 5.0) & (np.abs(x[:, 1]) < 5.0))
    distance = np.sqrt((x[:, 0] - 3.0) * (x[:, 0] - 3.0) + (x[:, 1] - 2.0) * (x[:, 1] - 2.0))
    speed = np.sqrt(x[:, 2] * x[:, 2] + x[:, 3] * x[:, 3])
    penalty = np.where(off, np.float32(10_000.0), np.float32(0.0))
    return distance + speed * 0.1 + penalty


@pytest.mark.parametrize("control_cost", [False, True])
@pytest.mark.parametrize("compile", [True, False])
def test_a_model_equal_to_a_built_in_one_gives_the_planners_plan(control_cost, compile):
    env = tmppi.make("point")
    env.reset(seed=0)
    native = tmppi.Planner(env, warm_start="shift", control_cost=control_cost, u_init=[0.0, 0.0])
    c = native.config
    ours = tmppi.MPPI(
        point_dynamics, point_cost, nx=4, noise_sigma=np.diag(np.square(c["noise_sigma"])),
        num_samples=c["samples"], horizon=c["horizon"], lambda_=c["temperature"],
        u_min=env.control_lower, u_max=env.control_upper, seed=5,
        exploration=c["exploration"], control_cost=control_cost, compile=compile,
    )
    assert ours.compiled == compile
    native.reset(5)
    for _ in range(8):
        u_native = native.command(env)
        u_ours = ours.command(env.state)
        assert u_ours.tobytes() == u_native.tobytes()
        assert ours.U.tobytes() == native.solution["plan"].tobytes()
        assert ours.cost_total.tobytes() == native.costs.tobytes()
        assert ours.omega.tobytes() == native.weights.tobytes()
        env.step(u_native)


def test_the_plan_shifts_in_zeros_by_default_as_documented():
    mppi = tmppi.MPPI(lambda x, u: x + u * 0.1, lambda x, u: (x[:, 0] - 1.0) ** 2, nx=1,
                      noise_sigma=[[0.5]], num_samples=64, horizon=5)
    assert mppi.config["u_init"] == [0.0]
    given = tmppi.MPPI(lambda x, u: x + u * 0.1, lambda x, u: (x[:, 0] - 1.0) ** 2, nx=1,
                       noise_sigma=[[0.5]], num_samples=64, horizon=5, u_init=[0.25])
    assert given.config["u_init"] == [0.25]


def test_a_single_sided_bound_is_mirrored_as_pytorch_mppi_mirrors_it():
    for bounds in (dict(u_max=[1.5]), dict(u_min=[-1.5])):
        mppi = tmppi.MPPI(lambda x, u: x + u * 0.1, lambda x, u: (x[:, 0] - 100.0) ** 2,
                          nx=1, noise_sigma=[[25.0]], num_samples=64, horizon=5, **bounds)
        mppi.command([0.0])
        samples = mppi.perturbed_action
        assert samples.min() >= -1.5 and samples.max() <= 1.5, bounds
        assert samples.min() == -1.5 and samples.max() == 1.5, "both bounds are reached"


def test_the_plan_is_settable_as_in_pytorch_mppi():
    for compile in (True, False):
        mppi = tmppi.MPPI(lambda x, u: x + u * 0.1, lambda x, u: (x[:, 0] - 1.0) ** 2, nx=1,
                          noise_sigma=[[0.5]], num_samples=64, horizon=5, u_min=-1.0,
                          u_max=1.0, compile=compile)
        mppi.U = np.full((5, 1), 3.0)
        assert mppi.U.tobytes() == np.ones((5, 1), np.float32).tobytes(), "clamped"
        with pytest.raises(ValueError, match=r"shape \(5, 1\)"):
            mppi.U = np.zeros(5)
        with pytest.raises(ValueError, match="not finite"):
            mppi.U = np.full((5, 1), np.nan)
        assert mppi.U.tobytes() == np.ones((5, 1), np.float32).tobytes(), "kept"
        # The next command starts from the plan set: its mean is that plan, shifted.
        mppi.command([0.0])
        assert mppi.solution["status"] == "planned"


def test_pytorch_mppis_u_per_command_change_horizon_and_get_rollouts():
    def line(**options):
        return tmppi.MPPI(lambda x, u: x + u * 0.1, lambda x, u: (x[:, 0] - 1.0) ** 2, nx=1,
                          noise_sigma=[[0.5]], num_samples=64, horizon=5, u_min=-1.0,
                          u_max=1.0, **options)

    three = line(u_per_command=3)
    controls = three.command([0.0])
    assert controls.shape == (3, 1) and controls.tobytes() == three.U[:3].tobytes()
    with pytest.raises(ValueError, match="u_per_command"):
        line(u_per_command=0)

    mppi = line()
    mppi.command([0.0])
    plan = mppi.U.copy()
    mppi.change_horizon(8)
    assert mppi.T == 8 and mppi.U.shape == (8, 1) and mppi.compiled
    assert mppi.U[:5].tobytes() == plan.tobytes() and not mppi.U[5:].any(), "u_init zeros"
    assert mppi.command([0.0]).shape == (1,) and mppi.perturbed_action.shape == (64, 8, 1)
    mppi.change_horizon(3)
    assert mppi.U.shape == (3, 1)

    rollouts = mppi.get_rollouts([0.25], num_rollouts=2)
    assert rollouts.shape == (2, 4, 1) and rollouts[0, 0, 0] == np.float32(0.25)
    want = np.float32(0.25) + np.cumsum(mppi.U[:, 0] * np.float32(0.1), dtype=np.float32)
    np.testing.assert_allclose(rollouts[1, 1:, 0], want, rtol=1e-6)
    assert rollouts[0].tobytes() == rollouts[1].tobytes()


def test_it_reaches_a_goal_and_reports_its_samples():
    goal = np.array([1.0, -0.5], dtype=np.float32)
    mppi = tmppi.MPPI(
        lambda x, u: x + u * 0.1,
        lambda x, u: np.sum((x - goal) ** 2, axis=1),
        nx=2, noise_sigma=np.eye(2) * 0.25, num_samples=256, horizon=12,
        u_min=-1.0, u_max=1.0, terminal_state_cost=lambda x: 10 * np.sum((x - goal) ** 2, axis=1),
    )
    x = np.zeros(2, dtype=np.float32)
    for _ in range(80):
        x = x + mppi.command(x) * 0.1
    assert np.linalg.norm(x - goal) < 0.1, x
    assert mppi.U.shape == (12, 2) and mppi.perturbed_action.shape == (256, 12, 2)
    assert np.all(np.abs(mppi.perturbed_action) <= 1.0)
    assert mppi.cost_total.shape == (256,) and abs(float(mppi.omega.sum()) - 1.0) < 1e-4
    assert mppi.solution["status"] == "planned"


def test_the_same_seed_gives_the_same_plans_and_reset_starts_again():
    def make():
        return tmppi.MPPI(
            lambda x, u, t: x + u, lambda x, u, t: (x[:, 0] - 1.0) ** 2 + 0.01 * t,
            nx=1, noise_sigma=[[0.5]], num_samples=64, horizon=5, step_dependent_dynamics=True, seed=3,
        )
    a, b = make(), make()
    first = [a.command([0.2]).copy() for _ in range(3)]
    assert [b.command([0.2]).tobytes() for _ in range(3)] == [u.tobytes() for u in first]
    a.reset()
    assert a.command([0.2]).tobytes() == first[0].tobytes()


def test_a_callbacks_error_propagates_and_leaves_the_planner_as_it_was():
    calls = {"n": 0}

    def flaky(x, u):
        calls["n"] += 1
        if calls["n"] == 6:  # the second command's second step (H = 4)
            raise RuntimeError("the model broke")
        return x + u

    mppi = tmppi.MPPI(flaky, lambda x, u: x[:, 0] ** 2, nx=1, noise_sigma=[[1.0]], num_samples=16,
                      horizon=4, compile=False)
    mppi.command([1.0])
    plan = mppi.U.copy()
    with pytest.raises(RuntimeError, match="the model broke"):
        mppi.command([1.0])
    assert mppi.U.tobytes() == plan.tobytes()
    mppi.command([1.0])  # it goes on


def test_a_callback_that_calls_its_own_planner_is_an_error_not_a_hang():
    holder = {}

    def cost(x, u):
        holder["mppi"].U  # the plan, read from inside the planner's own step
        return x[:, 0] ** 2

    mppi = tmppi.MPPI(lambda x, u: x + u, cost, nx=1, noise_sigma=[[1.0]], num_samples=8, horizon=3,
                      compile=False)
    holder["mppi"] = mppi
    with pytest.raises(ValueError, match="in use: it cannot be called from inside its own step"):
        mppi.command([1.0])
    assert mppi.U.shape == (3, 1)  # usable again afterwards


def test_bad_models_and_settings_are_clear_errors():
    # The callbacks' own checks (the tracer's are in test_trace.py).
    ok = dict(nx=2, noise_sigma=np.eye(2), num_samples=8, horizon=3, compile=False)
    cost = lambda x, u: np.zeros(len(x))  # noqa: E731
    with pytest.raises(ValueError, match=r"dynamics returned shape \(8, 3\)"):
        tmppi.MPPI(lambda x, u: np.zeros((len(x), 3)), cost, **ok).command([0, 0])
    with pytest.raises(ValueError, match=r"running_cost returned shape \(8, 1\)"):
        tmppi.MPPI(lambda x, u: x, lambda x, u: np.zeros((8, 1)), **ok).command([0, 0])
    with pytest.raises(TypeError, match="must return numbers"):
        tmppi.MPPI(lambda x, u: x, lambda x, u: np.array(["a"] * 8), **ok).command([0, 0])
    with pytest.raises(ValueError, match="diagonal"):
        tmppi.MPPI(lambda x, u: x, cost, nx=2, noise_sigma=[[1, 0.5], [0.5, 1]])
    with pytest.raises(ValueError, match="positive"):
        tmppi.MPPI(lambda x, u: x, cost, nx=2, noise_sigma=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="samples"):
        tmppi.MPPI(lambda x, u: x, cost, nx=2, noise_sigma=np.eye(2), num_samples=0, compile=False)
    mppi = tmppi.MPPI(lambda x, u: x, cost, **ok)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        mppi.command([0, 0, 0])
    with pytest.raises(ValueError, match="NaN|non-finite"):
        mppi.command([np.nan, 0])
