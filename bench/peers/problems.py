"""The two planning problems of tmppi, written for the peers.

One planning step of each task is read from a folder written by
`tmppi bench --export DIR` (see README.md for the format). This module holds:

- `Task` and `load_task`: the exported problem (state, mean, bounds, the discs the
  rollouts test, racing's lane field, fixed samples, tmppi's costs and plan);
- `numpy_rollout`: the dynamics and stage costs, vectorised over samples with numpy
  (float32);
- `torch_problem`: the same dynamics and running cost as functions in the form that
  pytorch_mppi expects (float32 tensors, batch over samples).

The arithmetic follows crates/tmppi-envs (nav2d.rs, racing.rs, obstacles.rs, field.rs)
and tmppi's fastmath.rs step by step, in float32, so the costs agree with tmppi's up to float rounding:

- navigation, x = [px, py, θ], u = [v, ω]:
  px' = clamp(px + v cos θ dt, −10, 10), py' likewise with sin θ, θ' = wrap(θ + ω dt);
  c = ‖p − goal‖ + 10000 · collision (|px| ≥ 10, or |py| ≥ 10, or a disc hit);
- racing, x = [px, py, θ, v], u = [a, δ]:
  px' = clamp(px + v cos θ dt, −40, 40), py' likewise, θ' = wrap(θ + v tan δ / L dt),
  v' = clamp(v + a dt, −8, 8) (the old v in the position and heading updates);
  c = 2 e_c² + 3 e_l² + 2 (v − 8)² + 10000 · collision (off the lane, or a disc
  hit), against the reference of horizon step t;
- a disc hit at horizon step t (obstacles.rs, ReachableDiscs::hits): p beyond
  reach_t of the rollouts' origin (NaN included), or within the margin-inflated radius
  of an exported disc centre, squared distances against squared radii;
- off the lane (field.rs, ClearanceField::blocked_lanes): the clearance field's
  bilinear interpolation at p, from the exported i8 node values, below the margin
  (off the field and NaN: blocked);
- wrap(a) = ((a + π) mod 2π) − π in [−π, π) (Rust's rem_euclid: an exact fmod, plus
  2π when negative);
- S_k = Σ_{t=0}^{H−1} c(x_{t+1}, t), summed in float32 in order of t, no terminal cost.
"""

import json
import os
from dataclasses import dataclass, field

import numpy as np

F32 = np.float32
PI = F32(np.pi)
TAU = F32(2.0 * np.pi)
# Weight and limit of racing's optional heading-error indicator (off by default).
HEADING_PENALTY = F32(5000.0)
HEADING_LIMIT = F32(np.pi / 4.0)


@dataclass
class Task:
    """One exported planning step of one task (arrays in float32)."""

    name: str
    samples: int  # K of the exported step
    horizon: int  # H
    state_dim: int
    control_dim: int
    dt: np.float32
    temperature: float
    noise_sigma: np.ndarray  # (m,)
    exploration: float
    lower: np.ndarray  # (m,)
    upper: np.ndarray  # (m,)
    state: np.ndarray  # (n,)
    mean: np.ndarray  # (H, m)
    costs: np.ndarray  # (K,) tmppi's sample costs
    collided: np.ndarray  # (K,) bool
    plan: np.ndarray  # (H, m) tmppi's Σ w_k V_k
    controls: np.ndarray  # (K, H, m) the clamped samples V the costs belong to
    map_half: np.float32
    penalty: np.float32
    # the discs the rollouts test (both tasks)
    disc_centres: np.ndarray  # (D, 2)
    disc_radius: np.float32  # margin-inflated
    disc_origin: np.ndarray  # (2,) the rollouts' start
    disc_reach: np.ndarray  # (H,) reach_t after control t
    # navigation
    goal: np.ndarray = field(default_factory=lambda: np.zeros(2, F32))
    # racing
    references: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), F32))
    max_speed: np.float32 = F32(8.0)
    wheelbase: np.float32 = F32(1.0)
    heading_indicator: bool = False
    # racing's lane field: node (i, j) at (−half + i cell, −half + j cell), index
    # j * nodes + i, value in units of lane_step (integers, held as float32)
    lane: np.ndarray = field(default_factory=lambda: np.zeros(0, F32))
    lane_half: np.float32 = F32(0.0)
    lane_cell: np.float32 = F32(0.1)
    lane_nodes: int = 0
    lane_step: np.float32 = F32(0.0)
    lane_margin: np.float32 = F32(0.0)


def load_task(directory, name):
    """Reads `name`.json and its sample and lane files from `directory`."""
    with open(os.path.join(directory, name + ".json")) as f:
        d = json.load(f)
    k, h, m = d["samples"], d["horizon"], d["control_dim"]
    controls = np.fromfile(os.path.join(directory, d["samples_file"]), dtype="<f4")
    if controls.size != k * h * m:
        raise ValueError(f"{d['samples_file']}: {controls.size} floats, expected K·H·m = {k * h * m}")
    discs = d["discs"]
    reach = np.asarray(discs["reach"], dtype=F32)
    if reach.size != h:
        raise ValueError(f"discs: {reach.size} reach values, expected H = {h}")
    bounds = np.asarray(d["bounds"], dtype=F32).reshape(m, 2)
    task = Task(
        name=d["task"],
        samples=k,
        horizon=h,
        state_dim=d["state_dim"],
        control_dim=m,
        dt=F32(d["dt"]),
        temperature=float(d["temperature"]),
        noise_sigma=np.asarray(d["noise_sigma"], dtype=F32),
        exploration=float(d["exploration"]),
        lower=bounds[:, 0].copy(),
        upper=bounds[:, 1].copy(),
        state=np.asarray(d["state"], dtype=F32),
        mean=np.asarray(d["mean"], dtype=F32).reshape(h, m),
        costs=np.asarray(d["costs"], dtype=F32),
        collided=np.asarray(d["collided"], dtype=bool),
        plan=np.asarray(d["plan"], dtype=F32).reshape(h, m),
        controls=controls.reshape(k, h, m),
        map_half=F32(d["map_half_size"]),
        penalty=F32(d["collision_penalty"]),
        disc_centres=np.asarray(discs["centres"], dtype=F32).reshape(-1, 2),
        disc_radius=F32(discs["radius"]),
        disc_origin=np.asarray(discs["origin"], dtype=F32),
        disc_reach=reach,
    )
    if task.name == "nav2d":
        task.goal = np.asarray(d["goal"], dtype=F32)
    elif task.name == "racing":
        task.references = np.asarray(d["references"], dtype=F32).reshape(-1, 3)
        task.max_speed = F32(d["max_speed"])
        task.wheelbase = F32(d["wheelbase"])
        task.heading_indicator = bool(d.get("heading_indicator", False))
        lane = d["lane"]
        nodes = int(lane["nodes"])
        values = np.fromfile(os.path.join(directory, lane["file"]), dtype=np.int8)
        if values.size != nodes * nodes:
            raise ValueError(f"{lane['file']}: {values.size} nodes, expected {nodes}² = {nodes * nodes}")
        task.lane = values.astype(F32)
        task.lane_half = F32(lane["half_size"])
        task.lane_cell = F32(lane["cell"])
        task.lane_nodes = nodes
        task.lane_step = F32(lane["step"])
        task.lane_margin = F32(lane["margin"])
    else:
        raise ValueError(f"unknown task {task.name!r}")
    return task


# ----------------------------------------------------------------------------- numpy


def np_wrap(a):
    """wrap(a) = ((a + π) mod 2π) − π in float32, as tmppi's fastmath::wrap_angle."""
    r = np.fmod(a + PI, TAU)
    r = np.where(r < 0, r + TAU, r)
    w = r - PI
    return np.where(w >= PI, w - TAU, w)


def np_disc_hit(task, t, px, py):
    """Whether each point at horizon step t hits the exported discs (NaN: a hit).

    As obstacles.rs's ReachableDiscs::hits: a hit when not (p − origin)² ≤ reach_t² (beyond reach,
    or NaN), or when (p − c)² ≤ radius² for some centre c (the same as hits's
    nearest squared distance ≤ radius²); dx² + dy² in float32.
    """
    ox, oy = task.disc_origin
    reach = task.disc_reach[min(t, len(task.disc_reach) - 1)]
    dx, dy = px - ox, py - oy
    hit = ~(dx * dx + dy * dy <= reach * reach)
    radius_sq = task.disc_radius * task.disc_radius
    for cx, cy in task.disc_centres:
        dx, dy = px - cx, py - cy
        hit |= dx * dx + dy * dy <= radius_sq
    return hit


def np_lane_blocked(task, px, py):
    """Whether each point is off racing's lane in the planner's view (off the field and
    NaN: blocked).

    As field.rs: u = (px + half) · (1 / cell) in float32, v likewise; off the field
    unless 0 ≤ u < nodes − 1 and 0 ≤ v < nodes − 1 (clearance −127 steps), else the
    bilinear interpolation of the four nodes of cell (⌊u⌋, ⌊v⌋) at (u − ⌊u⌋, v − ⌊v⌋);
    blocked unless the clearance is at least the margin.
    """
    n = task.lane_nodes
    inv_cell = F32(1.0) / task.lane_cell
    cells = F32(n - 1)
    u = (px + task.lane_half) * inv_cell
    v = (py + task.lane_half) * inv_cell
    inside = (u >= 0) & (u < cells) & (v >= 0) & (v < cells)
    u = np.where(inside, u, F32(0))
    v = np.where(inside, v, F32(0))
    fu, fv = np.floor(u), np.floor(v)
    a, b = u - fu, v - fv
    k = fv.astype(np.int64) * n + fu.astype(np.int64)
    q = task.lane
    f00, f10, f01, f11 = q[k], q[k + 1], q[k + n], q[k + n + 1]
    lower = f00 + a * (f10 - f00)
    upper = f01 + a * (f11 - f01)
    clearance = (lower + b * (upper - lower)) * task.lane_step
    clearance = np.where(inside, clearance, F32(-127) * task.lane_step)
    return ~(clearance >= task.lane_margin)


def np_nav_step(task, px, py, th, v, om):
    """One unicycle step for arrays of samples; returns (px', py', θ')."""
    dt, half = task.dt, task.map_half
    s, c = np.sin(th), np.cos(th)
    px = np.clip(px + v * c * dt, -half, half)
    py = np.clip(py + v * s * dt, -half, half)
    th = np_wrap(th + om * dt)
    return px, py, th


def np_nav_cost(task, t, px, py):
    """Navigation stage cost and collision flag at horizon step t for arrays of positions."""
    half = task.map_half
    hit = (np.abs(px) >= half) | (np.abs(py) >= half) | np_disc_hit(task, t, px, py)
    dx, dy = px - task.goal[0], py - task.goal[1]
    dist = np.sqrt(dx * dx + dy * dy)
    return dist + np.where(hit, task.penalty, F32(0)), hit


def np_racing_step(task, px, py, th, v, a, delta):
    """One bicycle step for arrays of samples; returns (px', py', θ', v')."""
    dt, half, vmax = task.dt, task.map_half, task.max_speed
    s, c = np.sin(th), np.cos(th)
    px_next = np.clip(px + v * c * dt, -half, half)
    py_next = np.clip(py + v * s * dt, -half, half)
    th_next = np_wrap(th + v * np.tan(delta) / task.wheelbase * dt)
    v_next = np.clip(v + a * dt, -vmax, vmax)
    return px_next, py_next, th_next, v_next


def np_racing_cost(task, t, px, py, th, v):
    """Racing stage cost and collision flag at horizon step t for arrays of states."""
    refs = task.references
    xr, yr, thr = refs[min(t, len(refs) - 1)]
    sr, cr = np.sin(thr), np.cos(thr)
    dx, dy = px - xr, py - yr
    contouring = sr * dx - cr * dy
    lag = -cr * dx - sr * dy
    speed = v - task.max_speed
    cost = F32(2) * contouring * contouring + F32(3) * lag * lag + F32(2) * speed * speed
    if task.heading_indicator:
        cost = cost + np.where(np.abs(np_wrap(th - thr)) > HEADING_LIMIT, HEADING_PENALTY, F32(0))
    hit = np_lane_blocked(task, px, py) | np_disc_hit(task, t, px, py)
    return cost + np.where(hit, task.penalty, F32(0)), hit


def numpy_rollout(task, state, controls):
    """Sample costs S (K,) and collision flags (K,) of controls laid out (H, m, K).

    The (H, m, K) layout keeps each control of one step contiguous over the samples,
    so every operation below is one vectorised pass over K float32 values.
    """
    h, _, k = controls.shape
    total = np.zeros(k, dtype=F32)
    collided = np.zeros(k, dtype=bool)
    x = [np.full(k, s, dtype=F32) for s in state]
    for t in range(h):
        u0, u1 = controls[t, 0], controls[t, 1]
        if task.name == "nav2d":
            x = np_nav_step(task, x[0], x[1], x[2], u0, u1)
            c, hit = np_nav_cost(task, t, x[0], x[1])
        else:
            x = np_racing_step(task, x[0], x[1], x[2], x[3], u0, u1)
            c, hit = np_racing_cost(task, t, x[0], x[1], x[2], x[3])
        total += c
        collided |= hit
    return total, collided


# ----------------------------------------------------------------------------- torch


def torch_problem(task):
    """(dynamics, running_cost) for pytorch_mppi with step_dependent_dynamics=True.

    Both take a batch of states (K, n), controls (K, m) and the horizon step t, in
    float32; running_cost is evaluated on the state after the control (pytorch_mppi
    calls dynamics, then running_cost on the new state), as tmppi's c(x_{t+1}, t).
    """
    import torch

    f32 = torch.float32
    pi = torch.tensor(float(PI), dtype=f32)
    tau = torch.tensor(float(TAU), dtype=f32)
    dt = torch.tensor(float(task.dt), dtype=f32)
    half = float(task.map_half)
    penalty = torch.tensor(float(task.penalty), dtype=f32)
    # The discs: reach_t² of every horizon step (the last one repeated if there are
    # fewer), a 1-D tensor indexed by t (see the references below), and radius².
    reach = task.disc_reach[[min(t, len(task.disc_reach) - 1) for t in range(task.horizon)]]
    reach_sq = torch.from_numpy(reach * reach)
    origin_x, origin_y = float(task.disc_origin[0]), float(task.disc_origin[1])
    centres = [(float(cx), float(cy)) for cx, cy in task.disc_centres]
    radius_sq = float(task.disc_radius * task.disc_radius)

    def wrap(a):
        r = torch.fmod(a + pi, tau)
        r = torch.where(r < 0, r + tau, r)
        w = r - pi
        return torch.where(w >= pi, w - tau, w)

    def disc_hit(px, py, t):
        dx, dy = px - origin_x, py - origin_y
        hit = ~(dx * dx + dy * dy <= reach_sq[t])
        for cx, cy in centres:
            dx, dy = px - cx, py - cy
            hit = hit | (dx * dx + dy * dy <= radius_sq)
        return hit

    if task.name == "nav2d":
        goal_x, goal_y = float(task.goal[0]), float(task.goal[1])

        def dynamics(x, u, t):
            th = x[:, 2]
            v = u[:, 0]
            px = torch.clamp(x[:, 0] + v * torch.cos(th) * dt, -half, half)
            py = torch.clamp(x[:, 1] + v * torch.sin(th) * dt, -half, half)
            return torch.stack((px, py, wrap(th + u[:, 1] * dt)), dim=1)

        def running_cost(x, u, t):
            px, py = x[:, 0], x[:, 1]
            hit = (px.abs() >= half) | (py.abs() >= half) | disc_hit(px, py, t)
            dx, dy = px - goal_x, py - goal_y
            return torch.sqrt(dx * dx + dy * dy) + torch.where(hit, penalty, 0.0)

        return dynamics, running_cost

    # The reference of every horizon step (the last one repeated if there are fewer),
    # as 1-D tensors indexed by t: indexing with t (no min(t, last) in Python) lets
    # torch.compile treat t as a dynamic integer instead of compiling once per step.
    steps = [min(t, len(task.references) - 1) for t in range(task.horizon)]
    refs = torch.from_numpy(task.references[steps].copy())
    ref_x, ref_y, ref_heading = refs[:, 0].clone(), refs[:, 1].clone(), refs[:, 2].clone()
    ref_sin = torch.sin(ref_heading)
    ref_cos = torch.cos(ref_heading)
    vmax = float(task.max_speed)
    wheelbase = torch.tensor(float(task.wheelbase), dtype=f32)
    heading_indicator = task.heading_indicator
    lane = torch.from_numpy(task.lane)
    nodes = task.lane_nodes
    cells = float(nodes - 1)
    lane_half = float(task.lane_half)
    inv_cell = float(F32(1.0) / task.lane_cell)
    lane_step = float(task.lane_step)
    lane_margin = float(task.lane_margin)
    off_field = float(F32(-127) * task.lane_step)

    def lane_blocked(px, py):
        u = (px + lane_half) * inv_cell
        v = (py + lane_half) * inv_cell
        inside = (u >= 0) & (u < cells) & (v >= 0) & (v < cells)
        u = torch.where(inside, u, 0.0)
        v = torch.where(inside, v, 0.0)
        fu, fv = torch.floor(u), torch.floor(v)
        a, b = u - fu, v - fv
        k = fv.to(torch.int64) * nodes + fu.to(torch.int64)
        f00, f10, f01, f11 = lane[k], lane[k + 1], lane[k + nodes], lane[k + nodes + 1]
        lower = f00 + a * (f10 - f00)
        upper = f01 + a * (f11 - f01)
        clearance = (lower + b * (upper - lower)) * lane_step
        clearance = torch.where(inside, clearance, off_field)
        return ~(clearance >= lane_margin)

    def dynamics(x, u, t):
        th, v = x[:, 2], x[:, 3]
        px = torch.clamp(x[:, 0] + v * torch.cos(th) * dt, -half, half)
        py = torch.clamp(x[:, 1] + v * torch.sin(th) * dt, -half, half)
        th_next = wrap(th + v * torch.tan(u[:, 1]) / wheelbase * dt)
        v_next = torch.clamp(v + u[:, 0] * dt, -vmax, vmax)
        return torch.stack((px, py, th_next, v_next), dim=1)

    def running_cost(x, u, t):
        px, py = x[:, 0], x[:, 1]
        dx, dy = px - ref_x[t], py - ref_y[t]
        contouring = ref_sin[t] * dx - ref_cos[t] * dy
        lag = -ref_cos[t] * dx - ref_sin[t] * dy
        speed = x[:, 3] - vmax
        cost = 2.0 * contouring * contouring + 3.0 * lag * lag + 2.0 * speed * speed
        if heading_indicator:
            off = wrap(x[:, 2] - ref_heading[t]).abs() > float(HEADING_LIMIT)
            cost = cost + torch.where(off, float(HEADING_PENALTY), 0.0)
        hit = lane_blocked(px, py) | disc_hit(px, py, t)
        return cost + torch.where(hit, penalty, 0.0)

    return dynamics, running_cost
