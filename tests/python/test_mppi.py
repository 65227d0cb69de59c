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

    # pytorch_mppi 0.9.1's get_rollouts: (num_rollouts, T, nx), the states after each
    # control; a start state per rollout, or another plan U.
    rollouts = mppi.get_rollouts([0.25], num_rollouts=2)
    assert rollouts.shape == (2, 3, 1)
    want = np.float32(0.25) + np.cumsum(mppi.U[:, 0] * np.float32(0.1), dtype=np.float32)
    np.testing.assert_allclose(rollouts[1, :, 0], want, rtol=1e-6)
    assert rollouts[0].tobytes() == rollouts[1].tobytes()
    other = mppi.get_rollouts([[0.0], [1.0]], U=np.ones((4, 1)))
    assert other.shape == (2, 4, 1)
    np.testing.assert_allclose(other[:, -1, 0], [0.4, 1.4], rtol=1e-6)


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


def line(compile=True, **options):
    """x' = x + 0.1 u in 1-D, cost (x - 1)^2, |u| <= 1."""
    settings = dict(nx=1, noise_sigma=[[0.5]], num_samples=64, horizon=5, u_min=-1.0,
                    u_max=1.0, compile=compile)
    settings.update(options)
    dynamics = settings.pop("dynamics", lambda x, u: x + u * DT)
    cost = settings.pop("running_cost", lambda x, u: (x[:, 0] - 1.0) ** 2)
    return tmppi.MPPI(dynamics, cost, **settings)


def rolled(x0, plans):
    """The states (K, T) of `line` after each control of `plans` (K, T, 1), as float32."""
    x = np.full(len(plans), np.float32(x0))
    out = []
    for t in range(plans.shape[1]):
        x = x + plans[:, t, 0] * DT
        out.append(x)
    return np.stack(out, axis=1)


@pytest.mark.parametrize("compile", [True, False])
def test_terminal_state_cost_takes_pytorch_mppis_trajectories_or_the_last_state(compile):
    def last_state(x):
        return 10.0 * (x[:, 0] - 1.0) ** 2

    def trajectories(states, actions):  # pytorch_mppi's form, its own idiom
        return 10.0 * np.sum((states[..., -1, :] - 1.0) ** 2, axis=-1)

    a = line(compile, terminal_state_cost=last_state)
    b = line(compile, terminal_state_cost=trajectories)
    assert a.compiled == b.compiled == compile
    for _ in range(3):
        ua, ub = a.command([0.2]), b.command([0.2])
        if compile:  # the same program: the same bits
            assert ua.tobytes() == ub.tobytes() and a.cost_total.tobytes() == b.cost_total.tobytes()
        else:
            np.testing.assert_allclose(ua, ub, atol=1e-6)
            np.testing.assert_allclose(a.cost_total, b.cost_total, rtol=1e-6)


def test_a_terminal_cost_of_the_whole_trajectory_is_called_back_with_pytorch_mppis_arrays():
    seen = {}

    def third_state(states, actions):  # reads the state after the third control
        seen["shapes"] = (states.shape, actions.shape)
        if isinstance(actions, np.ndarray):  # called back, not traced
            seen["actions"] = np.array(actions)
        return states[..., 2, 0] + 0.0 * actions[..., -1, 0]

    zero = lambda x, u: x[:, 0] * 0.0  # noqa: E731
    with pytest.raises(tmppi.TraceError, match=r"states at step 2.*states\[\.\.\., -1, :\]"):
        line(True, running_cost=zero, terminal_state_cost=third_state)
    with pytest.warns(RuntimeWarning, match="calls the model back"):
        mppi = line("auto", running_cost=zero, terminal_state_cost=third_state,
                    control_cost=False)
    assert not mppi.compiled
    mppi.command([0.25])
    assert seen["shapes"] == ((1, 64, 5, 1), (1, 64, 5, 1))
    samples = mppi.perturbed_action
    assert seen["actions"][0].tobytes() == samples.tobytes()
    np.testing.assert_allclose(mppi.cost_total, rolled(0.25, samples)[:, 2], rtol=1e-6)

    def reads_actions(states, actions):
        return np.sum(actions[..., -1, :] ** 2, axis=-1)

    with pytest.raises(tmppi.TraceError, match="terminal cost's actions"):
        line(True, terminal_state_cost=reads_actions)
    # With rollout_samples = M the trajectories are (M, K, T, nx).
    mppi = line(False, terminal_state_cost=third_state, rollout_samples=3)
    mppi.command([0.0])
    assert seen["shapes"] == ((3, 64, 5, 1), (3, 64, 5, 1))


@pytest.mark.parametrize("compile", [True, False])
def test_sample_null_action_makes_sample_0_the_zero_plan_clamped(compile):
    sigma = np.array([0.5, 0.25], dtype=np.float32)
    mppi = tmppi.MPPI(
        lambda x, u: x + u * DT, lambda x, u: np.sum((x - 1.0) ** 2, axis=1), nx=2,
        noise_sigma=np.diag(sigma ** 2), num_samples=40, horizon=4, lambda_=2.0,
        u_min=[0.5, -1.0], u_max=[1.0, 1.0], sample_null_action=True, compile=compile)
    assert mppi.compiled == compile
    mppi.U = np.tile([0.75, 0.5], (4, 1))
    mppi.command([0.0, 0.0])
    v = mppi.perturbed_action
    null = np.tile(np.float32([0.5, 0.0]), (4, 1))  # zero, clamped to the bounds
    assert v[0].tobytes() == null.tobytes()
    assert not np.array_equal(v[1], null)
    # Its cost: the null plan's rollout, and the control cost of eps = null - U, as in
    # pytorch_mppi (its noise is perturbed_action - U).
    mean = v[0] - mppi.noise[0]
    np.testing.assert_allclose(mean, [[0.75, 0.5]] * 3 + [[0.0, 0.0]], atol=1e-6)  # U shifted
    x, stage = np.zeros(2, np.float32), 0.0
    for u in null:
        x = x + u * DT
        stage += np.sum((x - 1.0) ** 2)
    control = 2.0 * np.sum(mean / sigma ** 2 * (null - mean))
    assert control < 0
    np.testing.assert_allclose(mppi.cost_total[0], stage + control, rtol=1e-5)


@pytest.mark.parametrize("compile", [True, False])
def test_noise_abs_cost_puts_the_noises_magnitude_in_the_control_cost(compile):
    zero = lambda x, u: x[:, 0] * 0.0  # noqa: E731
    for abs_cost in (False, True):
        mppi = line(compile, running_cost=zero, lambda_=0.5, noise_abs_cost=abs_cost)
        mppi.U = np.full((5, 1), 0.4)
        mppi.command([0.0])
        noise = mppi.noise[..., 0]
        assert (noise > 0).any() and (noise < 0).any()
        mean = (mppi.perturbed_action - mppi.noise)[0, :, 0]
        term = np.abs(noise) if abs_cost else noise
        want = 0.5 * np.sum(mean / np.float32(0.5) * term, axis=1)
        np.testing.assert_allclose(mppi.cost_total, want, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="noise_abs_cost"):
        line(compile, noise_abs_cost=True, control_cost=False)


def test_rollout_samples_averages_m_rollouts_of_a_stochastic_model_as_pytorch_mppi():
    rng = np.random.default_rng(0)
    calls = {"rows": [], "costs": []}

    def noisy(x, u):
        calls["rows"].append(len(x))
        return x + u * DT + rng.normal(0.0, 0.05, x.shape).astype(np.float32)

    def cost(x, u):
        c = (x[:, 0] - 1.0) ** 2
        calls["costs"].append(np.array(c))
        return c

    M, K, T = 4, 32, 5
    with pytest.warns(RuntimeWarning, match="calls the model back"):
        mppi = tmppi.MPPI(noisy, cost, nx=1, noise_sigma=[[0.5]], num_samples=K, horizon=T,
                          rollout_samples=M, rollout_var_cost=0.3, rollout_var_discount=0.9,
                          terminal_state_cost=lambda x: 5.0 * x[:, 0] ** 2, control_cost=False)
    calls["rows"].clear()
    calls["costs"].clear()
    mppi.command([0.0])
    assert calls["rows"] == [M * K] * T
    c = np.stack(calls["costs"]).reshape(T, M, K)  # M-major rows, as pytorch_mppi's
    last = mppi._callbacks.states.reshape(M, K)
    want = (c.sum(axis=0).mean(axis=0) + (5.0 * last ** 2).mean(axis=0)
            + 0.3 * np.sum(c.var(axis=1, ddof=1) * 0.9 ** np.arange(T)[:, None], axis=0))
    np.testing.assert_allclose(mppi.cost_total, want, rtol=1e-5)
    assert mppi.M == M

    # A traced model is deterministic: its M rollouts would be one; it rolls out once.
    one, many = line(True), line(True, rollout_samples=M)
    assert many.compiled
    one.command([0.0])
    many.command([0.0])
    assert one.cost_total.tobytes() == many.cost_total.tobytes()


@pytest.mark.parametrize("compile", [True, False])
def test_a_candidate_is_chosen_when_it_is_cheaper_and_is_a_sample_either_way(compile):
    good, bad = np.ones((5, 1)), -np.ones((5, 1))
    chosen = []
    for candidate, index in ((good, 1), (bad, 0)):
        mppi = line(compile)
        mppi.command([0.0], candidate=candidate)
        s = mppi.solution
        assert s["chosen_candidate"] == index and s["rejected_candidates"] == 0
        v = mppi.perturbed_action
        assert v[0].tobytes() == np.zeros((5, 1), np.float32).tobytes(), "the mean, no noise"
        assert v[1].tobytes() == candidate.astype(np.float32).tobytes(), "the candidate"
        mean = (v - mppi.noise)[2]  # sampled around the cheaper
        np.testing.assert_allclose(mean, candidate if index else np.zeros((5, 1)), atol=1e-6)
        chosen.append(mppi.cost_total[:2].copy())
    # propose(state) offers plans the same way, several at once; a NaN one is skipped.
    states = []

    def propose(state):
        states.append(state)
        return np.stack([bad, np.full((5, 1), np.nan), np.clip(good * 3, 0, 3)])

    mppi = line(compile, propose=propose)
    mppi.command([0.5])
    assert states[0].tolist() == [0.5]
    s = mppi.solution
    assert s["chosen_candidate"] == 3 and s["rejected_candidates"] == 1
    assert mppi.perturbed_action[3].max() == 1.0, "clamped to the bounds"
    # Without a candidate the next command plans as a planner without the hook.
    with pytest.raises(ValueError, match=r"plan \(5, 1\) or plans"):
        mppi.command([0.5], candidate=np.ones(5))
    with pytest.raises(ValueError, match="at most 7"):
        line(compile).command([0.5], candidate=np.ones((8, 5, 1)))


def test_traced_and_called_back_candidates_score_alike():
    for candidate in (np.full((5, 1), 0.8), -np.ones((5, 1))):
        traced, called = line(True), line(False)
        for _ in range(3):
            np.testing.assert_allclose(traced.command([0.1], candidate=candidate),
                                       called.command([0.1], candidate=candidate), atol=1e-5)
            assert traced.solution["chosen_candidate"] == called.solution["chosen_candidate"]
            np.testing.assert_allclose(traced.cost_total, called.cost_total, rtol=1e-5)


def goal_model(**options):
    """A 2-D point with named parameters: the goal (2,), a weight (), obstacles (N, 2)."""
    def dynamics(x, u, gain):
        return x + u * DT * gain

    def cost(x, u, goal, weight, obstacles):
        gx, gy = goal
        c = weight * ((x[:, 0] - gx) ** 2 + (x[:, 1] - gy) ** 2)
        for ox, oy in obstacles:
            c = c + np.where((x[:, 0] - ox) ** 2 + (x[:, 1] - oy) ** 2 < 0.04, 100.0, 0.0)
        return c

    def terminal(x, goal, **rest):
        return 10.0 * np.sum((x - goal) ** 2, axis=1)

    params = {"goal": np.array([1.0, 2.0]), "weight": 0.5, "gain": 1.5,
              "obstacles": [[0.5, 0.5], [0.2, 0.9]]}
    settings = dict(nx=2, noise_sigma=np.eye(2) * 0.25, num_samples=128, horizon=8,
                    u_min=-1.0, u_max=1.0, terminal_state_cost=terminal, params=params)
    settings.update(options)
    return tmppi.MPPI(dynamics, cost, **settings)


def test_named_parameters_are_traced_inputs_and_agree_with_the_callbacks():
    traced, called = goal_model(compile=True), goal_model(compile=False)
    assert traced.compiled and not called.compiled
    assert set(traced.params) == {"goal", "weight", "gain", "obstacles"}
    x = np.zeros(2, np.float32)
    for _ in range(3):
        np.testing.assert_allclose(traced.command(x), called.command(x), atol=1e-5)
        np.testing.assert_allclose(traced.cost_total, called.cost_total, rtol=1e-5)
    # A new goal, without tracing again: both head for it.
    calls = []
    traced._model.dynamics_fn = lambda *a, **k: calls.append(a)  # never called again
    for mppi in (traced, called):
        mppi.params["goal"] = [-1.0, -2.0]
        mppi.set_params(weight=1.0)
        assert mppi.params["goal"].tolist() == [-1.0, -2.0]
    for _ in range(3):
        u, v = traced.command(x), called.command(x)
        np.testing.assert_allclose(u, v, atol=1e-5)
        np.testing.assert_allclose(traced.cost_total, called.cost_total, rtol=1e-5)
    assert (u < 0).all(), u
    assert calls == []
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        traced.params["goal"] = [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="non-finite"):
        traced.set_params(goal=[np.nan, 0.0])
    with pytest.raises(KeyError, match="no parameter 'gaol'"):
        traced.set_params(gaol=[0.0, 0.0])
    with pytest.raises(ValueError, match="read-only"):
        traced.params["goal"][0] = 5.0
    assert traced.params["goal"].tolist() == [-1.0, -2.0]
    with pytest.raises(ValueError, match="'x' is also dynamics's argument 1"):
        tmppi.MPPI(lambda x, u: x + u, lambda x, u: x[:, 0], nx=1, noise_sigma=[[1.0]],
                   params={"x": 1.0})


def test_u_scale_scales_what_the_model_sees_as_pytorch_mppi():
    scaled = line(True, u_scale=2.0)
    written = line(True, dynamics=lambda x, u: x + (u * 2.0) * DT)
    called = line(False, u_scale=2.0)
    for _ in range(3):
        u = scaled.command([0.0])
        assert u.tobytes() == written.command([0.0]).tobytes()
        np.testing.assert_allclose(u, called.command([0.0]), atol=1e-6)
    np.testing.assert_allclose(scaled.get_rollouts([0.0])[0, :, 0],
                               np.cumsum(scaled.U[:, 0] * 2.0 * DT), rtol=1e-5)


def test_pytorch_mppis_other_names():
    mppi = line(True, U_init=np.full((5, 1), 0.5), noise_mu=[0.0], device="cuda")
    assert mppi.get_action_sequence().tolist() == [[0.5]] * 5
    mppi.shift_nominal_trajectory()
    assert mppi.U[:, 0].tolist() == [0.5, 0.5, 0.5, 0.5, 0.0]
    # Refining without shifting: the samples are drawn around the plan as it is.
    plan = mppi.U.copy()
    mppi.command([0.0], shift_nominal_trajectory=False, info={"note": 1})
    np.testing.assert_allclose((mppi.perturbed_action - mppi.noise)[0], plan, atol=1e-6)
    assert mppi.info == {"note": 1} and mppi.state.tolist() == [0.0]
    plan = mppi.U.copy()
    mppi.command([0.0])
    np.testing.assert_allclose((mppi.perturbed_action - mppi.noise)[0],
                               np.concatenate([plan[1:], np.zeros((1, 1))]), atol=1e-6)
    w = mppi.cost_total_non_zero
    np.testing.assert_allclose(w / w.sum(), mppi.omega, rtol=1e-4)
    assert mppi.get_params().startswith("K=64 T=5 M=1 lambda=1.0")
    with pytest.raises(ValueError, match="noise_mu"):
        line(True, noise_mu=[0.1])
    with pytest.raises(ValueError, match="specific_action_sampler"):
        line(True, specific_action_sampler=object())
    with pytest.warns(RuntimeWarning):
        untraced = line("auto", running_cost=lambda x, u: np.arcsin(x[:, 0] * 0.1))
    untraced.command([0.0])
    with pytest.raises(tmppi.TraceError, match="arcsin"):
        untraced.compile()
    mppi.compile()  # traced already: nothing to do
    assert mppi.compiled


@pytest.mark.parametrize("compile", [True, False])
def test_the_sampled_trajectories_come_from_get_rollouts_not_record_rollouts(compile):
    with pytest.raises(ValueError, match=r"get_rollouts\(state, U=mppi.perturbed_action\)"):
        line(compile, record_rollouts=True)
    mppi = line(compile)
    mppi.command([0.25])
    samples = mppi.perturbed_action
    states = mppi.get_rollouts([0.25], U=samples)
    assert states.shape == (64, 5, 1)
    np.testing.assert_allclose(states[:, :, 0], rolled(0.25, samples), rtol=1e-6)
    # A start state per plan, and the plans' count must match the states'.
    starts = np.linspace(0.0, 1.0, 64, dtype=np.float32)[:, None]
    np.testing.assert_allclose(mppi.get_rollouts(starts, U=samples)[:, -1, 0],
                               rolled(0.0, samples)[:, -1] + starts[:, 0], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="3 start states for 64 plans"):
        mppi.get_rollouts(np.zeros((3, 1)), U=samples)


def test_the_docs_list_every_other_setting_and_each_is_taken():
    import ast
    import pathlib
    import re

    docs = (pathlib.Path(__file__).resolve().parents[2] / "docs" / "python.md").read_text()
    section = docs.split("### Other settings (`**config`)", 1)[1].split("\n#", 1)[0]
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]+) \|", section, flags=re.M))
    listed = set(rows)
    mppi = line()
    # The defaults the table gives are those in effect (the unset ones are skipped).
    unset = {"vector_unit": "avx512", "record_rollouts": False}
    for field, default in rows.items():
        assert ast.literal_eval(default.strip().strip("`")) == mppi.config.get(
            field, unset.get(field)), field
    # The settings that tmppi.MPPI's own arguments set (num_samples, lambda_, ...).
    named = {"samples", "horizon", "temperature", "noise_sigma", "u_init",
             "sample_null_action", "noise_abs_cost"}
    assert set(mppi.config) - named <= listed, set(mppi.config) - named - listed
    for field in listed - {"record_rollouts"}:
        value = mppi.config.get(field, unset.get(field))
        assert line(**{field: value}).config.get(field) == mppi.config.get(field), field
