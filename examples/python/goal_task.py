#!/usr/bin/env python3
"""Your own task with parameters: a point mass reaching a goal among discs, the goal and
the discs' centres drawn per episode by `reset` and read by the traced model as named
parameters; then collected, trained and evaluated natively, as pendulum_task.py does.

    python examples/python/goal_task.py [--out runs/goal-task] [--maps 200]
        [--episodes 100] [--samples 50 100 200] [--collect-samples 500] [--no-teacher]

The task: a double integrator in the plane, state (x, y, vx, vy, hit), control the
acceleration (ax, ay) with |a| ≤ 2 per axis, dt = 0.1. It starts at rest at the origin;
the goal is 6 m away in a random direction (`goal`, a vector (2,)); 8 discs of radius
0.5 m (`obstacles`, a table (8, 2)) lie around the way, none within 1 m of the start or
the goal. The cost of a step is the squared distance to the goal, 0.1 |v|², 0.01 |a|²
and 100 per disc the point is inside; `hit` becomes 1 at the first contact and stays
so. An episode succeeds when the point is within 0.3 m of the goal, below 1 m/s, without
having touched a disc; it ends there, or after 150 steps (15 s).
"""

import numpy as np

import tmppi
from task_pipeline import main

DT, RADIUS, DISCS, DISTANCE = 0.1, 0.5, 8, 6.0


def dynamics(x, u, obstacles):
    """One step: the velocity, then the position; `hit` at the first contact."""
    vx = x[:, 2] + u[:, 0] * DT
    vy = x[:, 3] + u[:, 1] * DT
    px = x[:, 0] + vx * DT
    py = x[:, 1] + vy * DT
    hit = x[:, 4]
    for ox, oy in obstacles:
        hit = np.maximum(hit, (px - ox) ** 2 + (py - oy) ** 2 < RADIUS ** 2)
    return np.stack([px, py, vx, vy, hit], axis=1)


def running_cost(x, u, goal, obstacles):
    """Distance to the goal, speed, effort, and a penalty inside a disc."""
    gx, gy = goal
    cost = (x[:, 0] - gx) ** 2 + (x[:, 1] - gy) ** 2
    cost = cost + 0.1 * (x[:, 2] ** 2 + x[:, 3] ** 2) + 0.01 * (u[:, 0] ** 2 + u[:, 1] ** 2)
    for ox, oy in obstacles:
        inside = (x[:, 0] - ox) ** 2 + (x[:, 1] - oy) ** 2 < RADIUS ** 2
        cost = cost + np.where(inside, 100.0, 0.0)
    return cost


def reached(x, goal):
    """Near the goal, slow, and never touched a disc."""
    gx, gy = goal
    near = (x[:, 0] - gx) ** 2 + (x[:, 1] - gy) ** 2 < 0.3 ** 2
    slow = x[:, 2] ** 2 + x[:, 3] ** 2 < 1.0
    return near & slow & (x[:, 4] < 0.5)


def reset(seed):
    """The episode's goal and discs, drawn from numpy's Generator of its seed: the goal
    6 m away, the discs around the segment to it, clear of the start and the goal."""
    g = np.random.default_rng(seed)
    angle = g.uniform(-np.pi, np.pi)
    goal = DISTANCE * np.array([np.cos(angle), np.sin(angle)])
    along, across = goal / DISTANCE, np.array([-np.sin(angle), np.cos(angle)])
    discs = []
    while len(discs) < DISCS:
        c = g.uniform(0.0, DISTANCE) * along + g.uniform(-2.0, 2.0) * across
        if np.linalg.norm(c) > 1.0 + RADIUS and np.linalg.norm(c - goal) > 1.0 + RADIUS:
            discs.append(c)
    return np.zeros(5), {"goal": goal, "obstacles": np.array(discs)}


def task(samples: int = 500) -> tmppi.Task:
    return tmppi.Task("goal", dynamics, running_cost, nx=5, u_min=-2.0, u_max=2.0,
                      noise_sigma=np.diag([1.0, 1.0]), reset=reset, steps=150, horizon=20,
                      samples=samples, lambda_=1.0, success=reached,
                      state_names=["x_m", "y_m", "vx_mps", "vy_mps", "hit"],
                      control_names=["ax_mps2", "ay_mps2"])


if __name__ == "__main__":
    main(task, __doc__, "goal-task", 500)
