"""An MPPI in JAX (float32, `jax.jit`, `lax.scan` over the horizon): the same planning
step as tmppi's and numpy_mppi.py's, for both exported tasks.

The problems are problems.py's numpy code operation by operation, in jax.numpy;
`make_rollout` scans them over the horizon. One `command(state)` is one jitted call:

1. noise ε ~ N(0, diag(σ²)) (jax.random, the key split once per step), laid out
   (H, m, K);
2. samples: the first ⌊(1 − ρ) K⌋ are U + ε, the rest pure noise ε; all clamped to
   the control bounds;
3. rollout and stage costs, S_k summed over the horizon in order of t;
4. weights w = softmax(−(S − min S) / λ), non-finite costs get zero weight (none
   finite: the plan stays);
5. update U* = Σ_k w_k V_k, kept as the next step's mean (tmppi's default warm start
   "previous"); U*[0] comes back as a numpy array (so the call has finished).

One thread. XLA_FLAGS gets `--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1` before jax is imported (the usual recipe; the second
is none of XLA's flags, and XLA takes the string without complaint). They are not
enough on their own: XLA's CPU runtime sizes its thread pool by the CPUs its creator
may run on, and with the flags alone two of its threads still compute at once on
these 2 cores (per-thread CPU ticks, jax 0.12.1). So `_start_on_one_cpu` creates
JAX's CPU backend with the calling thread pinned to one CPU: XLA's threads (created
then, and the ones they create later) keep that one CPU, and the caller gets all its
CPUs back (torch's 2-thread rows in peers.py are not affected). JAX_PLATFORMS=cpu
unless set.
"""

import os

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
).strip()
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import lax  # noqa: E402

from problems import F32, HEADING_LIMIT, HEADING_PENALTY, PI, TAU  # noqa: E402


def _start_on_one_cpu():
    """Creates JAX's CPU backend (and so XLA's threads) pinned to one CPU, then gives
    the calling thread its CPUs back; returns that CPU."""
    allowed = os.sched_getaffinity(0)
    cpu = min(allowed)
    os.sched_setaffinity(0, {cpu})
    try:
        jax.devices()
    finally:
        os.sched_setaffinity(0, allowed)
    return cpu


XLA_CPU = _start_on_one_cpu()


def wrap(a):
    """wrap(a) = ((a + π) mod 2π) − π in float32, as problems.np_wrap."""
    r = jnp.fmod(a + PI, TAU)
    r = jnp.where(r < 0, r + TAU, r)
    w = r - PI
    return jnp.where(w >= PI, w - TAU, w)


def task_arrays(task):
    """The task's arrays the rollout reads, as jax arrays: an argument of the jitted
    step rather than constants baked into it. reach and references per horizon step
    (the last one repeated where there are fewer)."""
    steps = np.arange(task.horizon)
    p = {
        "reach": task.disc_reach[np.minimum(steps, len(task.disc_reach) - 1)],
        "centres": task.disc_centres.reshape(-1, 2, 1),  # (D, 2, 1): broadcast over K
        "origin": task.disc_origin,
    }
    if task.name == "racing":
        p["refs"] = task.references[np.minimum(steps, len(task.references) - 1)]
        p["lane"] = task.lane
    return {key: jnp.asarray(value) for key, value in p.items()}


def make_rollout(task):
    """rollout(p, state, v) -> (S (K,), collided (K,)) for controls v laid out (H, m, K)
    and p = task_arrays(task): problems.numpy_rollout in JAX, one lax.scan step per
    horizon step."""
    dt, half, penalty = task.dt, task.map_half, task.penalty
    radius_sq = task.disc_radius * task.disc_radius

    def disc_hit(p, reach, px, py):
        # problems.np_disc_hit: beyond reach (or NaN), or within a disc's radius.
        dx, dy = px - p["origin"][0], py - p["origin"][1]
        hit = ~(dx * dx + dy * dy <= reach * reach)
        dx, dy = px - p["centres"][:, 0], py - p["centres"][:, 1]  # (D, K)
        return hit | jnp.any(dx * dx + dy * dy <= radius_sq, axis=0)

    def nav(p, x, u, inputs):
        px, py, th = x
        v, om = u[0], u[1]
        s, c = jnp.sin(th), jnp.cos(th)
        px = jnp.clip(px + v * c * dt, -half, half)
        py = jnp.clip(py + v * s * dt, -half, half)
        th = wrap(th + om * dt)
        hit = (jnp.abs(px) >= half) | (jnp.abs(py) >= half) | disc_hit(p, inputs["reach"], px, py)
        dx, dy = px - task.goal[0], py - task.goal[1]
        cost = jnp.sqrt(dx * dx + dy * dy) + jnp.where(hit, penalty, F32(0))
        return (px, py, th), cost, hit

    n = task.lane_nodes
    inv_cell = F32(1.0) / task.lane_cell
    cells = F32(n - 1)

    def lane_blocked(q, px, py):
        # problems.np_lane_blocked: the clearance field's bilinear interpolation.
        u = (px + task.lane_half) * inv_cell
        v = (py + task.lane_half) * inv_cell
        inside = (u >= 0) & (u < cells) & (v >= 0) & (v < cells)
        u = jnp.where(inside, u, F32(0))
        v = jnp.where(inside, v, F32(0))
        fu, fv = jnp.floor(u), jnp.floor(v)
        a, b = u - fu, v - fv
        k = fv.astype(jnp.int32) * n + fu.astype(jnp.int32)
        f00, f10, f01, f11 = q[k], q[k + 1], q[k + n], q[k + n + 1]
        lower = f00 + a * (f10 - f00)
        upper = f01 + a * (f11 - f01)
        clearance = (lower + b * (upper - lower)) * task.lane_step
        clearance = jnp.where(inside, clearance, F32(-127) * task.lane_step)
        return ~(clearance >= task.lane_margin)

    def racing(p, x, u, inputs):
        px, py, th, v = x
        a, delta = u[0], u[1]
        s, c = jnp.sin(th), jnp.cos(th)
        px = jnp.clip(px + v * c * dt, -half, half)
        py = jnp.clip(py + v * s * dt, -half, half)
        th = wrap(th + v * jnp.tan(delta) / task.wheelbase * dt)
        v = jnp.clip(v + a * dt, -task.max_speed, task.max_speed)
        xr, yr, thr = inputs["ref"][0], inputs["ref"][1], inputs["ref"][2]
        sr, cr = jnp.sin(thr), jnp.cos(thr)
        dx, dy = px - xr, py - yr
        contouring = sr * dx - cr * dy
        lag = -cr * dx - sr * dy
        speed = v - task.max_speed
        cost = F32(2) * contouring * contouring + F32(3) * lag * lag + F32(2) * speed * speed
        if task.heading_indicator:
            cost = cost + jnp.where(jnp.abs(wrap(th - thr)) > HEADING_LIMIT, HEADING_PENALTY, F32(0))
        hit = lane_blocked(p["lane"], px, py) | disc_hit(p, inputs["reach"], px, py)
        return (px, py, th, v), cost + jnp.where(hit, penalty, F32(0)), hit

    stage = nav if task.name == "nav2d" else racing

    def rollout(p, state, v):
        k = v.shape[-1]

        def body(carry, inputs):
            x, total, collided = carry
            x, cost, hit = stage(p, x, inputs["u"], inputs)
            return (x, total + cost, collided | hit), None

        x = tuple(jnp.full(k, state[i], F32) for i in range(task.state_dim))
        inputs = {"u": v, "reach": p["reach"]}
        if "refs" in p:
            inputs["ref"] = p["refs"]
        start = (x, jnp.zeros(k, F32), jnp.zeros(k, bool))
        (_, total, collided), _ = lax.scan(body, start, inputs)
        return total, collided

    return rollout


def jax_rollout(task, state, controls):
    """Sample costs and collision flags (numpy) of controls laid out (H, m, K): the
    cross-check's entry, as problems.numpy_rollout."""
    costs, collided = jax.jit(make_rollout(task))(task_arrays(task), jnp.asarray(state), jnp.asarray(controls))
    return np.asarray(costs), np.asarray(collided)


class JaxMPPI:
    """MPPI for one exported task in JAX, with K samples and the task's horizon;
    numpy_mppi.NumpyMPPI's steps and semantics."""

    def __init__(self, task, samples, seed=0):
        h, m = task.horizon, task.control_dim
        # ⌊(1 − ρ) K⌋ as tmppi's MppiConfig::mean_samples (see numpy_mppi.py).
        mean_samples = int(np.floor((1.0 - task.exploration) * samples * (1.0 + 1e-6)))
        sigma = task.noise_sigma.reshape(1, m, 1)
        lower, upper = task.lower.reshape(1, m, 1), task.upper.reshape(1, m, 1)
        temperature = F32(task.temperature)
        rollout = make_rollout(task)

        def step(p, plan, key, state):
            key, noise_key = jax.random.split(key)
            v = jax.random.normal(noise_key, (h, m, samples), F32) * sigma
            v = v.at[:, :, :mean_samples].add(plan[:, :, None])
            v = jnp.clip(v, lower, upper)
            costs, _ = rollout(p, state, v)
            finite = jnp.isfinite(costs)
            best = jnp.min(jnp.where(finite, costs, jnp.inf))
            w = jnp.exp(-jnp.where(finite, costs - best, jnp.inf) / temperature)
            w = w / w.sum()
            plan = jnp.where(finite.any(), v @ w, plan)  # Σ_k w_k V_k: (H, m)
            return plan, key, plan[0]

        self._step = jax.jit(step)
        self.params = task_arrays(task)
        self.plan = jnp.asarray(task.mean)
        self.key = jax.random.key(seed)

    def command(self, state):
        """One planning step from `state`; returns the first control of the new plan."""
        self.plan, self.key, first = self._step(self.params, self.plan, self.key, jnp.asarray(state, F32))
        return np.asarray(first)
