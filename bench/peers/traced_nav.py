#!/usr/bin/env python3
"""tmppi's navigation, written in numpy for `tmppi.MPPI` to trace, checked and timed.

    python bench/peers/traced_nav.py [--export DIR] [--rounds 3] [--steps 60] [--plain]

(in the venv where tmppi is installed; DIR is written by `tmppi bench --export DIR`,
made in a temporary folder with `--tmppi BIN` when it is left out; `--check-only`
skips the timing, `--json-out FILE` keeps the numbers.)

`nav_model(task)` is the problem of problems.py (crates/tmppi-envs/src/nav2d.rs: the
unicycle, the goal distance, the exported discs with their per-step reach, the map
edge) written so that the tracer can follow it: batched over the K rows, the state
(K, 3) and control (K, 2) indexed by column, the discs and the goal Python constants
captured at trace time (tmppi.MPPI has no per-episode parameters yet), the reach a
function of the traced horizon step t. The multiply-adds the built-in kernel fuses
are fused with `tmppi.trace.fma` (`--plain`: plain numpy products and sums instead).
`planner(task)` is tmppi.MPPI over it with the exported settings (K, H, λ, σ, the
bounds, 20% pure-noise samples, the plan kept between steps, no control cost:
tmppi's navigation has none).

The script

1. cross-checks, on tmppi's exported clamped samples V (K = 256):
   - the numpy model on real arrays (the same functions the tracer traced) against
     tmppi's costs and collision flags;
   - the traced programs: tmppi.MPPI draws its noise from the built-in planner's
     streams, so with the export's seed (0), its mean and its state, one of its first
     61 planning steps draws exactly the exported samples (checked bit for bit, as
     `perturbed_action`), and `cost_total` is then the traced programs' costs of them.
     A sample collided when its cost reaches the penalty (H times the largest distance
     on the map is far below it). Against tmppi's costs and flags, and against the
     numpy model;
   passes at a relative difference of at most 1e-5 (of max(|S|, 1)) and no flag that
   differs;
2. replans the built-in planner's closed loop on `--maps` maps (`--loop-steps` steps
   each) with the port, step by step with the same noise and mean
   (`closed_loop_check`), and compares the costs the same way;
3. times, in interleaved rounds on one thread, the traced planner and the built-in
   nav2d planner (`tmppi.Planner`, the same engine build) at K = 500, both planning
   again and again from the exported state with the exported discs, and `tmppi bench
   --task nav2d --samples 500 --threads 1` (closed loop on the same map) for reference.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.dont_write_bytecode = True
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from problems import F32, load_task  # noqa: E402

import tmppi  # noqa: E402
from tmppi.trace import fma  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
PI = F32(np.pi)
TAU = F32(2.0 * np.pi)
INV_TAU = F32(1.0) / TAU
# The cross-check's tolerance: |S_port − S_tmppi| ≤ RTOL · max(|S_tmppi|, 1).
RTOL = 1e-5
# The export's planner seed and its last closed-loop step (crates/tmppi-cli/src/bench.rs).
EXPORT_SEED = 0
EXPORT_STEPS = 60
# The map the export plans on (tmppi_learn's EVALUATION_SEED_BASE), for the timing.
EXPORT_MAP = 1_000_000


def plain_fma(a, b, c):
    """a · b + c as plain numpy computes it: the product rounded, then the sum."""
    return a * b + c


def wrap(a, mad=fma):
    """((a + π) mod 2π) − π in [−π, π), as tmppi's fastmath::wrap_angle."""
    turns = np.floor((a + PI) * INV_TAU)
    w = mad(-turns, TAU, a)
    w = np.where(w >= PI, w - TAU, w)
    return np.where(w < -PI, w + TAU, w)


def reach_line(task):
    """(a, b) with reach_t = (t + 1) a + b in float32, bit for bit the exported reach of
    every horizon step t (obstacles.rs: (t + 1) · v_max dt 1.001 + 10⁻³), so that the
    program computes reach_t from the traced t instead of looking it up; then reach_t²
    is the built-in's reach_sq too (√(r²) = r in float32). The line through the first
    and last reach, its two coefficients moved by a few ulps until every step agrees."""
    r = task.disc_reach
    h = len(r)
    steps = np.arange(1, h + 1, dtype=F32)
    slope = (float(r[-1]) - float(r[0])) / (h - 1) if h > 1 else float(r[0])
    a0, b0 = F32(slope), F32(float(r[0]) - slope)

    def moved(x, ulps):
        return (np.asarray(x, F32).view(np.int32) + np.int32(ulps)).view(F32)

    for i in sorted(range(-4, 5), key=abs):
        for j in sorted(range(-64, 65), key=abs):
            a, b = moved(a0, i), moved(b0, j)
            if np.array_equal(steps * a + b, r):
                return F32(a), F32(b)
    raise ValueError(f"the exported reach is not a line in t: {r}")


def nav_model(task, fused=True, radius=None, goal=None):
    """(dynamics(x, u, t), running_cost(x, u, t)): navigation on (K, 3) states and (K, 2)
    controls, traceable (problems.py's np_nav_step and np_nav_cost, column by column).

    With `fused` (the default), the multiply-adds that nav2d.rs, obstacles.rs and
    fastmath.rs fuse (`mul_add`) are fused here too (`tmppi.trace.fma`): the position
    updates, the heading's wrap and every squared distance dx·dx + dy². The traced
    programs then do what the built-in kernel does, operation by operation. Without,
    plain numpy (a product and a sum, each rounded). `radius` and `goal` replace the
    exported ones (to check that a wrong port fails)."""
    mad = fma if fused else plain_fma
    dt, half, penalty = task.dt, task.map_half, task.penalty
    gx, gy = (F32(g) for g in (task.goal if goal is None else goal))
    radius = task.disc_radius if radius is None else F32(radius)
    radius_sq = radius * radius
    centres = [(F32(cx), F32(cy)) for cx, cy in task.disc_centres]
    ox, oy = (F32(o) for o in task.disc_origin)
    reach_a, reach_b = reach_line(task)

    def squared(dx, dy):
        return mad(dx, dx, dy * dy)

    def dynamics(x, u, t):
        px, py, th = x[:, 0], x[:, 1], x[:, 2]
        v, om = u[:, 0], u[:, 1]
        s, c = np.sin(th), np.cos(th)
        px = np.clip(mad(v * c, dt, px), -half, half)
        py = np.clip(mad(v * s, dt, py), -half, half)
        return np.stack((px, py, wrap(mad(om, dt, th), mad)), axis=1)

    def hit(x, t):
        """The collision test at horizon step t (the state after control t): the map
        edge, beyond reach_t of the rollouts' origin (NaN too), or inside a disc."""
        px, py = x[:, 0], x[:, 1]
        reach = (t + 1.0) * reach_a + reach_b
        # |px| ≥ half or |py| ≥ half, as one comparison (a NaN is caught by the reach).
        out = np.maximum(np.abs(px), np.abs(py)) >= half
        out = out | ~(squared(px - ox, py - oy) <= reach * reach)
        if centres:
            nearest = None
            for cx, cy in centres:
                d = squared(px - cx, py - cy)
                nearest = d if nearest is None else np.minimum(nearest, d)
            out = out | (nearest <= radius_sq)
        return out

    def running_cost(x, u, t):
        d = np.sqrt(squared(x[:, 0] - gx, x[:, 1] - gy))
        return d + np.where(hit(x, t), penalty, F32(0))

    running_cost.hit = hit
    return dynamics, running_cost


def numpy_costs(task, model, controls=None):
    """The model's functions on real arrays: sample costs S (K,) and collision flags of
    `controls` (K, H, m) (the exported samples by default), summed in float32 over t."""
    dynamics, running_cost = model
    v = task.controls if controls is None else controls
    k, h, _ = v.shape
    x = np.repeat(task.state[None].astype(F32), k, axis=0)
    total = np.zeros(k, F32)
    collided = np.zeros(k, bool)
    for t in range(h):
        u = np.ascontiguousarray(v[:, t, :])
        x = dynamics(x, u, t).astype(F32)
        total += running_cost(x, u, t).astype(F32)
        collided |= running_cost.hit(x, t)
    return total, collided


def planner(task, samples=None, model=None, compile=True, threads=1):
    """tmppi.MPPI over the traced model with the exported settings (K = `samples`)."""
    dynamics, running_cost = model or nav_model(task)
    mppi = tmppi.MPPI(
        dynamics, running_cost, nx=task.state_dim,
        noise_sigma=np.diag(np.square(task.noise_sigma.astype(np.float64))),
        num_samples=samples or task.samples, horizon=task.horizon,
        lambda_=task.temperature, u_min=task.lower, u_max=task.upper,
        step_dependent_dynamics=True, seed=EXPORT_SEED, compile=compile,
        exploration=task.exploration, warm_start="previous", control_cost=False,
        threads=threads,
    )
    if compile is not False and not mppi.compiled:
        raise RuntimeError("the navigation port did not trace")
    return mppi


def traced_costs(task, model=None):
    """The traced programs' costs of the exported samples, and the planning step that
    drew them (see the module's docs): (S (K,), collided (K,), step)."""
    mppi = planner(task, model=model)
    bound = task.horizon * float(np.hypot(2 * task.map_half, 2 * task.map_half))
    assert bound < float(task.penalty), "a cost at the penalty would not mean a collision"
    mppi.reset(EXPORT_SEED)
    for step in range(EXPORT_STEPS + 1):
        mppi.U = task.mean
        mppi.command(task.state)
        if mppi.perturbed_action.tobytes() == task.controls.tobytes():
            costs = mppi.cost_total
            return costs, costs >= task.penalty, step
    raise RuntimeError("no planning step drew the exported samples: the noise streams "
                       "or the settings differ from the export's")


def compare(ours, theirs, ours_hit, theirs_hit):
    """Max relative difference |a − b| / max(|b|, 1), differing flags, and pass/fail."""
    a, b = ours.astype(np.float64), theirs.astype(np.float64)
    rel = np.abs(a - b) / np.maximum(np.abs(b), 1.0)
    flags = int((np.asarray(ours_hit) != np.asarray(theirs_hit)).sum())
    worst = float(rel.max()) if rel.size else 0.0
    return {"max_rel_diff": worst, "out_of_tolerance": int((rel > RTOL).sum()),
            "flags_differ": flags, "collided": int(np.sum(theirs_hit)),
            "passed": bool(worst <= RTOL and flags == 0)}


def crosscheck(task, model=None):
    """The three comparisons of the module's docs, as a dict."""
    model = model or nav_model(task)
    np_costs, np_hit = numpy_costs(task, model)
    tr_costs, tr_hit, step = traced_costs(task, model)
    report = {
        "numpy_vs_tmppi": compare(np_costs, task.costs, np_hit, task.collided),
        "traced_vs_tmppi": compare(tr_costs, task.costs, tr_hit, task.collided),
        "traced_vs_numpy": compare(tr_costs, np_costs, tr_hit, np_hit),
        "bitwise_equal_samples": int(np.sum(tr_costs == task.costs)),
        "export_step": step,
        "samples": task.samples,
    }
    report["passed"] = all(report[k]["passed"] for k in
                           ("numpy_vs_tmppi", "traced_vs_tmppi", "traced_vs_numpy"))
    return report


def closed_loop_check(base, maps, steps, samples=64, seed=7, fused=True):
    """The traced port against the built-in planner beyond the export: on each map of
    `maps`, the built-in nav2d planner (K = `samples`, its default settings, noise
    seed `seed`) in closed loop for `steps` steps; at each, the port made for that
    instant (the env's state as the reach's origin, all of the map's discs: testing
    every disc gives what testing those in reach does) plans the same step with the
    same noise stream and mean, and its costs are compared with the built-in's (a cost
    at the penalty is a collision on both sides). The exported task gives the rest of
    the problem (dt, the map, the penalty, the goal, the reach per step, the radius)."""
    import copy

    rows = []
    for map_seed in maps:
        env = tmppi.make("nav2d")
        env.reset(seed=map_seed)
        builtin = tmppi.Planner(env, samples=samples, threads=1)
        builtin.reset(seed)
        mean = np.zeros((base.horizon, base.control_dim), F32)
        for step in range(steps):
            task = copy.copy(base)
            task.samples = samples
            task.state = env.state.astype(F32).copy()
            task.disc_origin = task.state[:2].copy()
            task.disc_centres = np.asarray(env.obstacles, F32).reshape(-1, 2)
            u = builtin.command(env)
            ours = planner(task, model=nav_model(task, fused))
            ours.reset(seed)
            for _ in range(step):  # the noise streams are keyed by the planning step
                ours.command(task.state)
            ours.U = mean
            ours.command(task.state)
            theirs = builtin.costs
            r = compare(ours.cost_total, theirs, ours.cost_total >= base.penalty,
                        theirs >= base.penalty)
            r.update(map=map_seed, step=step)
            rows.append(r)
            mean = builtin.solution["plan"].astype(F32)
            if env.step(u)[2]:
                break
    return {"steps": len(rows), "samples": samples,
            "max_rel_diff": max(r["max_rel_diff"] for r in rows),
            "flags_differ": sum(r["flags_differ"] for r in rows),
            "collided": sum(r["collided"] for r in rows),
            "passed": all(r["passed"] for r in rows), "rows": rows}


# ----------------------------------------------------------------------------- timing


def builtin_at_export(task):
    """The built-in nav2d env at the exported state: the export's closed loop replayed
    (map EXPORT_MAP, K = 256, seed 0, the first step from 4 on where 5% collide)."""
    env = tmppi.make("nav2d")
    env.reset(seed=EXPORT_MAP)
    p = tmppi.Planner(env, samples=task.samples, threads=1)
    p.reset(EXPORT_SEED)
    for step in range(EXPORT_STEPS + 1):
        state = env.state.copy()
        u = p.command(env)
        if step == EXPORT_STEPS or (step >= 4 and p.solution["collision_share"] >= 0.05):
            break
        env.step(u)
    if state.tobytes() != task.state.tobytes() or p.costs.tobytes() != task.costs.tobytes():
        raise RuntimeError("the replayed closed loop does not reach the exported step")
    return env


def time_steps(command, solution_ms, steps, warmup=5):
    """Median ms per call seen from Python and median planning ms inside the engine."""
    seen, inside = [], []
    for i in range(warmup + steps):
        started = time.perf_counter()
        command()
        elapsed = (time.perf_counter() - started) * 1e3
        if i >= warmup:
            seen.append(elapsed)
            inside.append(solution_ms())
    return statistics.median(seen), statistics.median(inside)


def bench_ms(binary, samples, steps):
    out = subprocess.run([str(binary), "bench", "--task", "nav2d", "--samples", str(samples),
                          "--threads", "1", "--steps", str(steps), "--json"],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)["planning"][0]["median_ms"]


def cpu_load():
    """(busy, total) jiffies of all CPUs, from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return sum(v) - v[3] - v[4], sum(v)


def timing(task, binary, samples=500, rounds=3, steps=60, fused=True):
    """Interleaved rounds: the traced planner, the built-in planner from Python, and
    `tmppi bench`; per round their medians."""
    env = builtin_at_export(task)
    state = task.state.copy()
    traced = planner(task, samples=samples, model=nav_model(task, fused))
    builtin = tmppi.Planner(env, samples=samples, threads=1)
    rows = []
    for _ in range(rounds):
        busy0, total0 = cpu_load()
        cpu0 = time.process_time()
        traced.reset(EXPORT_SEED)
        traced.U = task.mean
        tr = time_steps(lambda: traced.command(state),
                        lambda: traced.solution["planning_ms"], steps)
        builtin.reset(EXPORT_SEED)
        bi = time_steps(lambda: builtin.command(env),
                        lambda: builtin.solution["planning_ms"], steps)
        busy1, total1 = cpu_load()
        own = (time.process_time() - cpu0) * os.sysconf("SC_CLK_TCK")
        others = max(0.0, (busy1 - busy0 - own) / max(total1 - total0, 1))
        bench = bench_ms(binary, samples, steps) if binary else float("nan")
        rows.append({"traced_ms": tr[0], "traced_engine_ms": tr[1], "builtin_ms": bi[0],
                     "builtin_engine_ms": bi[1], "bench_ms": bench,
                     "ratio": tr[0] / bi[0], "engine_ratio": tr[1] / bi[1],
                     "ratio_vs_bench": tr[1] / bench, "others_cpu": others})
    return rows


def cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def export(binary, directory):
    """`tmppi bench --task nav2d --export DIR` (one short timing, which is discarded)."""
    subprocess.run([str(binary), "bench", "--task", "nav2d", "--samples", "50", "--steps", "1",
                    "--threads", "1", "--export", str(directory), "--json"],
                   capture_output=True, text=True, check=True)
    return directory


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--export", type=pathlib.Path, help="a `tmppi bench --export` folder")
    p.add_argument("--tmppi", type=pathlib.Path, default=ROOT / "target" / "release" / "tmppi")
    p.add_argument("--samples", type=int, default=500)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--maps", type=int, default=5,
                   help="maps of the closed-loop check (evaluation maps from the export's)")
    p.add_argument("--loop-steps", type=int, default=40, help="steps per map of that check")
    p.add_argument("--check-only", action="store_true", help="no timing")
    p.add_argument("--plain", action="store_true",
                   help="the port in plain numpy: no fused multiply-adds (tmppi.trace.fma)")
    p.add_argument("--json-out", type=pathlib.Path)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.export or export(args.tmppi, pathlib.Path(scratch) / "export")
        task = load_task(str(folder), "nav2d")
    fused = not args.plain
    result = {"cpu": cpu_name(), "vector_unit": tmppi.vector_unit(), "fused": fused,
              "crosscheck": crosscheck(task, nav_model(task, fused))}
    c = result["crosscheck"]
    print(f"cross-check on tmppi's exported samples (K = {c['samples']}, planning step "
          f"{c['export_step']} of the export's loop redrawn bit for bit):")
    for name in ("numpy_vs_tmppi", "traced_vs_tmppi", "traced_vs_numpy"):
        r = c[name]
        print(f"  {name.replace('_', ' ')}: max relative difference {r['max_rel_diff']:.2e}, "
              f"{r['out_of_tolerance']} out of 1e-5, {r['flags_differ']} collision flags "
              f"differ ({r['collided']} collided): {'PASS' if r['passed'] else 'FAIL'}")
    print(f"  traced costs bit for bit tmppi's: {c['bitwise_equal_samples']} of {c['samples']}")
    if args.maps > 0:
        loop = closed_loop_check(task, range(EXPORT_MAP, EXPORT_MAP + args.maps),
                                 args.loop_steps, samples=task.samples, fused=fused)
        result["closed_loop"] = {k: v for k, v in loop.items() if k != "rows"}
        print(f"closed loop, the built-in planner's steps replanned by the port ({args.maps} "
              f"maps, {loop['steps']} steps, K = {loop['samples']}): max relative difference "
              f"{loop['max_rel_diff']:.2e}, {loop['flags_differ']} collision flags differ "
              f"({loop['collided']} collided): {'PASS' if loop['passed'] else 'FAIL'}")
        c["passed"] = c["passed"] and loop["passed"]
    if not args.check_only:
        tool = args.tmppi if args.tmppi.is_file() else None
        rows = timing(task, tool, args.samples, args.rounds, args.steps, fused)
        result["timing"] = rows
        print(f"\n{result['cpu']} ({result['vector_unit']}), one thread, K = {args.samples}, "
              f"H = {task.horizon}, {args.steps} steps per round, medians:\n")
        print("| round | traced ms (engine) | built-in ms (engine) | ratio (engine) | "
              "tmppi bench ms | traced engine / bench | others' CPU |")
        print("|---|---|---|---|---|---|---|")
        for i, r in enumerate(rows):
            print(f"| {i + 1} | {r['traced_ms']:.4f} ({r['traced_engine_ms']:.4f}) | "
                  f"{r['builtin_ms']:.4f} ({r['builtin_engine_ms']:.4f}) | {r['ratio']:.2f} "
                  f"({r['engine_ratio']:.2f}) | {r['bench_ms']:.4f} | {r['ratio_vs_bench']:.2f} | "
                  f"{100 * r['others_cpu']:.0f}% |")
        med = statistics.median
        print(f"\nmedian ratio over rounds: {med(r['ratio'] for r in rows):.2f} "
              f"(engine {med(r['engine_ratio'] for r in rows):.2f}, "
              f"against tmppi bench {med(r['ratio_vs_bench'] for r in rows):.2f})")
    if args.json_out:
        args.json_out.write_text(json.dumps(result, indent=2))
    sys.exit(0 if c["passed"] else 1)


if __name__ == "__main__":
    main()
