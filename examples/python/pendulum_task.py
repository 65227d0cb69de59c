#!/usr/bin/env python3
"""Your own task, from model to learned warm start: gym's pendulum swing-up from random
starts, defined in numpy as a `tmppi.Task`, then collected, trained and evaluated
natively (the model is traced; Python runs only `reset`, once an episode).

    python examples/python/pendulum_task.py [--out runs/pendulum-task] [--maps 200]
        [--episodes 100] [--samples 50 100 200] [--collect-samples 1000] [--no-teacher]

The task: gym's Pendulum-v1 (g = 10, m = l = 1, dt = 0.05, |θ̇| ≤ 8, |u| ≤ 2, its cost
θ² + 0.1 θ̇² + 0.001 u², here on the state reached), with θ wrapped into [−π, π) at every
step so that the network sees one angle for one pose. An episode starts at θ ~ U[−π, π],
θ̇ ~ U[−1, 1] (numpy's Generator of the episode's seed) and ends as a success when the
pendulum is upright and nearly still, |θ| < 0.1 and |θ̇| < 0.5, or after 200 steps (10 s).
Its MPPI: pytorch_mppi's pendulum example's noise covariance 10, λ = 1 and horizon 15, over
the study's planner settings (the plan kept, a fifth of the samples pure noise).

`tmppi.collect` records MPPI's plans (K = --collect-samples) on --maps training starts
(seeds 100000, …), and a strong teacher's labels of the states it visits (K = 4 × that,
2 iterations; not with --no-teacher); a model is trained on each. `tmppi.evaluate` runs every method on --episodes held-out
starts (seeds 1000000, …) at each K of --samples, times each step, gives MPPI and
MPPI+shift the samples that fit in the learned step's time, and writes the report.
Every folder is verified and reused when the script runs again; Ctrl-C stops a stage,
and the next run resumes it.
"""

import numpy as np

import tmppi
from task_pipeline import main

DT, MAX_SPEED, MAX_TORQUE = 0.05, 8.0, 2.0


def wrap(th):
    """The angle in [−π, π)."""
    return (th + np.pi) % (2 * np.pi) - np.pi


def dynamics(x, u):
    """gym's Pendulum-v1 step, batched: x (K, 2) = (θ, θ̇), u (K, 1) the torque."""
    th, thdot = x[:, 0], x[:, 1]
    thdot = np.clip(thdot + (15.0 * np.sin(th) + 3.0 * u[:, 0]) * DT, -MAX_SPEED, MAX_SPEED)
    return np.stack([wrap(th + thdot * DT), thdot], axis=1)


def running_cost(x, u):
    """gym's cost, on the state reached."""
    return wrap(x[:, 0]) ** 2 + 0.1 * x[:, 1] ** 2 + 0.001 * u[:, 0] ** 2


def upright(x):
    """Swung up: upright and nearly still."""
    return (np.abs(wrap(x[:, 0])) < 0.1) & (np.abs(x[:, 1]) < 0.5)


def reset(seed):
    """A random start, the same for the same seed."""
    g = np.random.default_rng(seed)
    return np.array([g.uniform(-np.pi, np.pi), g.uniform(-1.0, 1.0)])


def task(samples: int = 1000) -> tmppi.Task:
    return tmppi.Task("pendulum", dynamics, running_cost, nx=2, u_min=-MAX_TORQUE,
                      u_max=MAX_TORQUE, noise_sigma=[[10.0]], reset=reset, steps=200,
                      horizon=15, samples=samples, lambda_=1.0, success=upright,
                      state_names=["theta", "theta_dot"], control_names=["torque"])


if __name__ == "__main__":
    main(task, __doc__, "pendulum-task", 1000)
