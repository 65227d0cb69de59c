"""`tmppi.MPPI` traces numpy models into programs the planner runs natively, and says
plainly when it cannot."""

import importlib.util
import re
import warnings

import numpy as np
import pytest

import tmppi
from conftest import ROOT

# The pendulum of examples/python/pendulum.py, as a user writes it: traced here.
_spec = importlib.util.spec_from_file_location("pendulum_example",
                                               ROOT / "examples" / "python" / "pendulum.py")
_example = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_example)
DT, dynamics, running_cost = _example.DT, _example.dynamics, _example.running_cost


def pendulum(dyn=dynamics, cost=running_cost, **options):
    settings = dict(nx=2, noise_sigma=[[10.0]], num_samples=200, horizon=15, u_min=[-2.0],
                    u_max=[2.0], seed=1)
    settings.update(options)
    return tmppi.MPPI(dyn, cost, **settings)


def test_a_traced_model_plans_as_its_callbacks_do_within_rounding():
    traced, called = pendulum(), pendulum(compile=False)
    assert traced.compiled and not called.compiled
    x = np.array([np.pi, 0.5], dtype=np.float32)
    for _ in range(20):
        u = traced.command(x)
        np.testing.assert_allclose(u, called.command(x), atol=1e-4)
        np.testing.assert_allclose(traced.cost_total, called.cost_total, rtol=1e-4, atol=1e-3)
        x = dynamics(x[None], u[None])[0].astype(np.float32)
    # It swings up as the callbacks do: the same plans, far faster.
    assert traced.solution["status"] == "planned"


def test_exp_log_tanh_tan_and_arctan2_trace_and_agree_with_numpy():
    def dyn(x, u):
        return np.stack([x[:, 0] + np.tanh(u[:, 0]) * DT,
                         x[:, 1] + np.arctan2(x[:, 1], x[:, 0] + 2.0) * DT], axis=1)

    def cost(x, u):
        powers = ((1.0 + x[:, 1] ** 2) ** 1.5 + 2.0 ** x[:, 0]
                  + (1.0 + np.abs(x[:, 0])) ** u[:, 0])
        return (np.exp(-x[:, 0] ** 2) + np.log(1.0 + x[:, 1] ** 2) + np.tan(0.1 * u[:, 0]) ** 2
                + 0.01 * powers)

    traced, called = pendulum(dyn, cost), pendulum(dyn, cost, compile=False)
    assert traced.compiled
    for _ in range(5):
        np.testing.assert_allclose(traced.command([0.3, -0.2]), called.command([0.3, -0.2]),
                                   atol=1e-4)
        np.testing.assert_allclose(traced.cost_total, called.cost_total, rtol=1e-5, atol=1e-5)


def test_the_step_and_a_terminal_cost_are_traced():
    def step_dynamics(x, u, t):
        return x + u * DT * (1.0 + t * 0.01)

    def step_cost(x, u, t):
        return (x[:, 0] - 1.0) ** 2 + t * 0.0

    def terminal(x):
        return 10.0 * np.abs(x[:, 0] - 1.0)

    options = dict(nx=1, noise_sigma=[[0.5]], num_samples=100, horizon=10,
                   step_dependent_dynamics=True, terminal_state_cost=terminal)
    traced = tmppi.MPPI(step_dynamics, step_cost, **options)
    called = tmppi.MPPI(step_dynamics, step_cost, compile=False, **options)
    assert traced.compiled
    for _ in range(5):
        np.testing.assert_allclose(traced.command([0.0]), called.command([0.0]), atol=1e-4)


def untraceable(case):
    def branching(x, u):
        if x[:, 0] > 0:
            return x
        return x + u

    def unknown(x, u):
        return np.arcsin(x) + u

    def writes_input(x, u):
        x[:, 0] = 0.0
        return x

    def batch_index(x, u):
        return x[0] + u

    def concrete(x, u):
        return np.asarray(x) + u

    def constant(x, u):
        return np.zeros((x.shape[0], 2))

    def wrong_shape(x, u):
        return x[:, 0] + u[:, 0]

    def nan(x, u):
        return x * np.nan + u

    calls = [0]

    def changing(x, u):
        calls[0] += 1
        return x * float(calls[0]) + u

    return {
        "branching": (branching, "Python branches on a traced value"),
        "unknown": (unknown, "np.arcsin is not supported"),
        "writes_input": (writes_input, "writing into an input"),
        "batch_index": (batch_index, "only the state/control axis"),
        "concrete": (concrete, "turned into a concrete one"),
        "constant": (constant, "not an array computed from its inputs"),
        "wrong_shape": (wrong_shape, "must return (200, 2)"),
        "nan": (nan, "is not finite"),
        "changing": (changing, "on a second call"),
    }[case]


@pytest.mark.parametrize("case", ["branching", "unknown", "writes_input", "batch_index",
                                  "concrete", "constant", "wrong_shape", "nan", "changing"])
def test_what_cannot_be_traced_is_said_with_the_function_and_the_line(case):
    model, message = untraceable(case)
    dyn = lambda x, u: model(x, u)  # noqa: E731
    dyn.__qualname__ = model.__qualname__
    cost = lambda x, u: x[:, 0] ** 2  # noqa: E731
    with pytest.raises(tmppi.TraceError, match=re.escape(message)) as raised:
        pendulum(dyn if case != "wrong_shape" else model, cost, nx=2, compile=True)
    text = str(raised.value)
    assert case in text or model.__qualname__ in text, text
    assert "line" in text, text


def test_auto_falls_back_to_the_callbacks_and_says_so_once():
    model, _ = untraceable("branching")
    with pytest.warns(RuntimeWarning, match="calls the model back") as caught:
        mppi = pendulum(model, running_cost)
    assert len(caught) == 1 and not mppi.compiled
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not pendulum(model, running_cost, compile=False).compiled
    with pytest.raises(ValueError, match="compile"):
        pendulum(compile="yes")


def test_a_program_too_large_falls_back_and_division_by_zero_is_no_finite_cost():
    def long(x, u):
        for _ in range(600):
            x = x + u * 0.0
        return x

    with pytest.warns(RuntimeWarning, match="more than the 512"):
        assert not pendulum(long, running_cost).compiled

    def divides(x, u):
        return x[:, 0] / (x[:, 1] - x[:, 1])

    for compile in (True, False):
        mppi = pendulum(dynamics, divides, compile=compile)
        assert mppi.compiled == compile
        with np.errstate(divide="ignore", invalid="ignore"), pytest.warns(
                RuntimeWarning, match="every rollout's cost was NaN or infinite"):
            mppi.command([0.0, 0.0])
        assert mppi.solution["status"] == "nofinitecost"


def test_fma_rounds_once_traced_and_on_arrays():
    from fractions import Fraction

    from tmppi.trace import fma

    f32 = np.float32
    # Rounding a·b + c to float64 and then to float32 rounds twice: here to 1 + 2⁻¹¹.
    a, c = f32(1 + 2**-12), f32(2**-60)
    assert fma(a, a, c) == f32(1 + 2**-11 + 2**-23)

    def once(a, b, c):  # a·b + c rounded once to float32, ties to even
        exact = Fraction(float(a)) * Fraction(float(b)) + Fraction(float(c))
        f = f32(float(exact))
        near = [f, np.nextafter(f, f32(np.inf)), np.nextafter(f, f32(-np.inf))]
        return min(near, key=lambda v: (abs(Fraction(float(v)) - exact), int(v.view(np.int32)) & 1))

    rng = np.random.default_rng(3)
    a, b = (rng.uniform(-4, 4, 300).astype(f32) for _ in range(2))
    for c in ((-(a.astype(np.float64) * b)).astype(f32), rng.uniform(-9, 9, 300).astype(f32)):
        got = fma(a, b, c)
        assert all(got[i] == once(a[i], b[i], c[i]) for i in range(len(a)))

    # Traced, the planner's mul_add: the same bits as on arrays, and as the callbacks.
    def dyn(x, u):
        return x + u[:, :1] * 0.0

    def cost(x, u):
        return fma(u[:, 0], u[:, 1], 0.3) + fma(2.0, 3.0, x[:, 0])

    options = dict(nx=1, noise_sigma=np.eye(2), num_samples=64, horizon=1, control_cost=False)
    for compile in (True, False):
        mppi = tmppi.MPPI(dyn, cost, compile=compile, **options)
        assert mppi.compiled == compile
        mppi.command(np.zeros(1))
        v = mppi.perturbed_action[:, 0]
        assert mppi.cost_total.tobytes() == (fma(v[:, 0], v[:, 1], 0.3) + f32(6.0)).tobytes()
