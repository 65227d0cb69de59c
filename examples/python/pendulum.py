#!/usr/bin/env python3
"""pytorch_mppi's pendulum example (tests/pendulum.py) written with tmppi.MPPI: gym's
Pendulum-v1 (theta = 0 upright), its settings (K = 1000, H = 15, noise covariance 10,
lambda = 1, |u| <= 2), swung up from hanging down. Prints the summed cost and whether
it ends upright.

    python examples/python/pendulum.py [--samples 1000] [--steps 200]
"""

import argparse
import time

import numpy as np

import tmppi

DT = 0.05


def dynamics(x, u):
    th, thdot = x[:, 0], x[:, 1]
    u = np.clip(u[:, 0], -2.0, 2.0)
    newthdot = np.clip(thdot + (15.0 * np.sin(th) + 3.0 * u) * DT, -8.0, 8.0)
    return np.stack([th + newthdot * DT, newthdot], axis=1)


def angle_normalize(x):
    return ((x + np.pi) % (2 * np.pi)) - np.pi


def running_cost(x, u):
    return angle_normalize(x[:, 0]) ** 2 + 0.1 * x[:, 1] ** 2 + 0.001 * u[:, 0] ** 2


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    mppi = tmppi.MPPI(
        dynamics, running_cost, nx=2, noise_sigma=[[10.0]], num_samples=args.samples,
        horizon=15, lambda_=1.0, u_min=[-2.0], u_max=[2.0], seed=args.seed,
    )
    x = np.array([np.pi, 0.0], dtype=np.float32)  # hanging down, at rest
    total, started = 0.0, time.perf_counter()
    for _ in range(args.steps):
        u = mppi.command(x)
        x = dynamics(x[None], u[None])[0].astype(np.float32)
        total += float(running_cost(x[None], u[None])[0])
    ms = (time.perf_counter() - started) * 1e3 / args.steps
    upright = abs(angle_normalize(x[0])) < 0.1
    print(f"K = {args.samples}: cost {total:.1f} over {args.steps} steps, "
          f"{'upright' if upright else 'not upright'} at the end, {ms:.2f} ms per step")


if __name__ == "__main__":
    main()
