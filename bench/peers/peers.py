#!/usr/bin/env python3
"""Peer benchmark: tmppi's two planning problems in pytorch_mppi, numpy and JAX.

    peers.py --export DIR [--ours DIR/ours.json] [--json-out FILE] [--quick]

DIR is written by `tmppi bench --export DIR`. The script

1. cross-checks, on tmppi's own fixed clamped samples V of each task, the sample costs
   of the numpy rollout, of pytorch_mppi's own rollout path
   (`MPPI._compute_rollout_costs`) and of the jitted JAX rollout against tmppi's
   costs (and the collision flags), and the weighted mean
   Σ w_k V_k against tmppi's plan (exits non-zero when a check fails);
2. times one full planning step (noise, rollout, cost, weights, update) from the
   exported state with the exported mean as the initial plan: pytorch_mppi
   `MPPI.command` with 1 and 2 torch threads and compiled with torch.compile
   (2 threads), the numpy MPPI (1 thread) and the JAX MPPI under jax.jit (1 thread;
   its first call, which compiles, timed apart);
3. prints one markdown table, with tmppi's own timings (`tmppi bench --json`) beside
   the peers' when --ours is given.
"""

import os

# numpy's BLAS (used for the weighted mean) single-threaded; torch's thread count is
# set explicitly per variant with torch.set_num_threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
import atexit  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

# A fresh torch.compile cache for each run, so the first compile time reported is a
# cold one whatever ran before (later settings of the same run may reuse parts of it).
if "TORCHINDUCTOR_CACHE_DIR" not in os.environ:
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="peers-inductor-")
    atexit.register(shutil.rmtree, os.environ["TORCHINDUCTOR_CACHE_DIR"], ignore_errors=True)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

sys.dont_write_bytecode = True  # no __pycache__ beside the sources
import time  # noqa: E402
from importlib import metadata  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import pytorch_mppi  # noqa: E402
from torch._dynamo.utils import counters  # noqa: E402

from jax_mppi import JaxMPPI, jax_rollout  # noqa: E402  (sets XLA_FLAGS, pins XLA to one CPU)
import jax  # noqa: E402  (after jax_mppi)
from numpy_mppi import NumpyMPPI  # noqa: E402
from problems import load_task, numpy_rollout, torch_problem  # noqa: E402

TASKS = ("nav2d", "racing")
SAMPLE_COUNTS = {
    "nav2d": [50, 100, 200, 300, 400, 500],
    "racing": [5000, 6000, 7000, 8000, 9000, 10000],
}
QUICK_SAMPLE_COUNTS = {"nav2d": [100, 500], "racing": [5000, 10000]}
# Cross-check tolerances.
COST_RTOL = 1e-3
MAX_FLIP_SHARE = 0.02
PLAN_TOL = 1e-3  # times the width of each control's bounds

# --------------------------------------------------------------------- pytorch_mppi


def make_pytorch_mppi(task, samples):
    """pytorch_mppi.MPPI set up as tmppi plans: same σ, λ, bounds, H; no extras.

    No terminal cost, one control per command, no null-action sample, no |ε| cost,
    one rollout per sample. Its always-on control-cost term λ Σ_t U_tᵀ Σ⁻¹ ε_t is part
    of its algorithm and stays (tmppi has it off by default): it is three small
    tensor operations per step.
    """
    dynamics, running_cost = torch_problem(task)
    sigma = torch.from_numpy(task.noise_sigma.astype(np.float32))
    return pytorch_mppi.MPPI(
        dynamics,
        running_cost,
        task.state_dim,
        noise_sigma=torch.diag(sigma * sigma),
        num_samples=samples,
        horizon=task.horizon,
        device="cpu",
        terminal_state_cost=None,
        lambda_=task.temperature,
        u_min=torch.from_numpy(task.lower.copy()),
        u_max=torch.from_numpy(task.upper.copy()),
        U_init=torch.from_numpy(task.mean.copy()),
        u_per_command=1,
        step_dependent_dynamics=True,
        rollout_samples=1,
        sample_null_action=False,
        noise_abs_cost=False,
    )


# ----------------------------------------------------------------------- cross-check


def weighted_plan(costs, controls, temperature):
    """Σ_k w_k V_k with w = softmax(−(S − min S) / λ), in float64."""
    s = costs.astype(np.float64)
    w = np.exp(-(s - s.min()) / temperature)
    w /= w.sum()
    return np.einsum("k,khm->hm", w, controls.astype(np.float64))


def compare_costs(task, peer_costs, peer_plan):
    """Compares a peer's sample costs and plan with tmppi's; returns a report dict.

    A sample passes when |S_peer − S_tmppi| ≤ 1e-3 · max(|S_tmppi|, 1). A sample that
    fails by at least half the collision penalty counts as a collision flip (a state
    within float rounding of a collision test's edge: a disc's radius, the reach, the
    lane's margin); up to 2% of K may flip.
    """
    ours = task.costs.astype(np.float64)
    peer = peer_costs.astype(np.float64)
    diff = np.abs(peer - ours)
    rel = diff / np.maximum(np.abs(ours), 1.0)
    bad = rel > COST_RTOL
    flips = bad & (diff >= 0.5 * float(task.penalty))
    other = bad & ~flips
    kept = ~flips
    plan_diff = np.abs(peer_plan - task.plan.astype(np.float64))
    plan_tol = PLAN_TOL * (task.upper - task.lower).astype(np.float64)
    plan_ok = bool((plan_diff <= plan_tol).all())
    # A flip of a low-cost sample moves the plan: then check that tmppi's plan is the
    # weighted mean of tmppi's own costs.
    own = np.abs(weighted_plan(task.costs, task.controls, task.temperature) - task.plan)
    plan_explained = (not plan_ok) and flips.any() and bool((own <= plan_tol).all())
    passed = (not other.any()) and flips.sum() <= MAX_FLIP_SHARE * task.samples
    passed = passed and (plan_ok or plan_explained)
    return {
        "max_abs_diff": float(diff[kept].max()) if kept.any() else 0.0,
        "max_rel_diff": float(rel[kept].max()) if kept.any() else 0.0,
        "out_of_tolerance": int(other.sum()),
        "collision_flips": int(flips.sum()),
        "flipped_samples": [int(i) for i in np.flatnonzero(flips)],
        "plan_max_abs_diff": float(plan_diff.max()),
        "plan_ok": plan_ok,
        "plan_explained_by_flips": plan_explained,
        "passed": bool(passed),
    }


def crosscheck(task):
    """Costs of tmppi's fixed samples by the numpy rollout, by pytorch_mppi and by JAX."""
    v = task.controls  # (K, H, m)
    in_bounds = bool(((v >= task.lower) & (v <= task.upper)).all())

    np_costs, np_hit = numpy_rollout(task, task.state, np.ascontiguousarray(v.transpose(1, 2, 0)))
    numpy_report = compare_costs(task, np_costs, weighted_plan(np_costs, v, task.temperature))
    numpy_report["collision_flag_differs"] = int((np_hit != task.collided).sum())

    torch.set_num_threads(1)
    mppi = make_pytorch_mppi(task, task.samples)
    mppi.state = torch.from_numpy(task.state.copy())
    with torch.no_grad():
        torch_costs, _, _ = mppi._compute_rollout_costs(torch.from_numpy(v.copy()))
    torch_costs = torch_costs.numpy()
    torch_report = compare_costs(task, torch_costs, weighted_plan(torch_costs, v, task.temperature))
    # pytorch_mppi returns costs only; its flags are read off the penalty (a flip moves
    # the cost by ≥ half the penalty, compare_costs counts those).
    torch_report["collision_flag_differs"] = torch_report["collision_flips"]

    jax_costs, jax_hit = jax_rollout(task, task.state, np.ascontiguousarray(v.transpose(1, 2, 0)))
    jax_report = compare_costs(task, jax_costs, weighted_plan(jax_costs, v, task.temperature))
    jax_report["collision_flag_differs"] = int((jax_hit != task.collided).sum())

    return {
        "task": task.name,
        "samples": task.samples,
        "horizon": task.horizon,
        "samples_in_bounds": in_bounds,
        "tmppi_collided": int(task.collided.sum()),
        "numpy": numpy_report,
        "pytorch_mppi": torch_report,
        "jax": jax_report,
        "passed": in_bounds and numpy_report["passed"] and torch_report["passed"] and jax_report["passed"],
    }


def print_crosscheck(result):
    """Prints one task's cross-check in a few lines."""
    print(
        f"## cross-check {result['task']}: K = {result['samples']}, H = {result['horizon']}, "
        f"{result['tmppi_collided']} of tmppi's samples collide, "
        f"samples within bounds: {result['samples_in_bounds']}"
    )
    for peer in ("numpy", "pytorch_mppi", "jax"):
        r = result[peer]
        flips = f"{r['collision_flips']} collision flips"
        if r["flipped_samples"]:
            flips += f" (samples {r['flipped_samples']})"
        plan = "ok" if r["plan_ok"] else ("explained by flips" if r["plan_explained_by_flips"] else "OFF")
        print(
            f"- {peer:12s}: costs max abs diff {r['max_abs_diff']:.3g}, max rel diff "
            f"{r['max_rel_diff']:.3g}, {r['out_of_tolerance']} out of tolerance, {flips}, "
            f"collision flag differs on {r['collision_flag_differs']}; plan max abs diff "
            f"{r['plan_max_abs_diff']:.3g} ({plan}) -> {'PASS' if r['passed'] else 'FAIL'}"
        )
    print(f"=> {result['task']}: {'PASS' if result['passed'] else 'FAIL'}\n")


# ---------------------------------------------------------------------------- timing


def quantile(sorted_values, q):
    """The same quantile as `tmppi bench`: the element at round((n − 1) q)."""
    return sorted_values[int(round((len(sorted_values) - 1) * q))]


def time_calls(step, warmup, calls):
    """Median and p90 (ms) of `calls` calls of step() after `warmup` calls, and the
    share of the cores that other processes used meanwhile."""
    begin = (time.perf_counter(), cpu_seconds())
    for _ in range(warmup):
        step()
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        step()
        times.append((time.perf_counter() - start) * 1e3)
    times.sort()
    return quantile(times, 0.5), quantile(times, 0.9), others_share(*begin)


def cpu_seconds():
    """(busy CPU seconds of the whole machine, CPU seconds of this process), now.

    The difference over a timing tells how much CPU other processes took meanwhile: a
    concurrent build on these 2 cores spoils the 2-thread numbers.
    """
    with open("/proc/stat") as f:
        fields = [int(v) for v in f.readline().split()[1:9]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = fields
    busy = (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")
    own = os.times()
    return busy, own.user + own.system


def others_share(start_wall, start_cpu):
    """Share of the machine's cores that other processes used since the start point."""
    wall = time.perf_counter() - start_wall
    busy, own = cpu_seconds()
    others = (busy - start_cpu[0]) - (own - start_cpu[1])
    return max(others, 0.0) / (wall * (os.cpu_count() or 1))


def time_pytorch_mppi(task, samples, threads, compiled, warmup, calls):
    """One timing row of pytorch_mppi: median, p90, others' share, compile time (s) or None.

    compiled: MPPI.compile() (torch.compile of the dynamics and running cost) first.
    """
    torch.set_num_threads(threads)
    mppi = make_pytorch_mppi(task, samples)
    state = torch.from_numpy(task.state.copy())
    compile_s = None
    if compiled:
        torch._dynamo.reset()
        counters.clear()
        mppi.compile()
        start = time.perf_counter()
        mppi.command(state, shift_nominal_trajectory=False)
        compile_s = time.perf_counter() - start
    # tmppi's default warm start ("previous"): plan again around the last plan.
    median, p90, others = time_calls(lambda: mppi.command(state, shift_nominal_trajectory=False), warmup, calls)
    if compiled and counters["graph_break"]:
        print(f"warning: torch.compile graph breaks: {dict(counters['graph_break'])}", file=sys.stderr)
    return median, p90, others, compile_s


def time_numpy(task, samples, warmup, calls):
    """One timing row of the numpy MPPI (single-threaded): median, p90, others' share."""
    mppi = NumpyMPPI(task, samples)
    return time_calls(lambda: mppi.command(task.state), warmup, calls)


def time_jax(task, samples, warmup, calls):
    """One timing row of the JAX MPPI (one CPU): median, p90, others' share, and the
    first call's time (s), which traces and compiles."""
    mppi = JaxMPPI(task, samples)
    state = jax.device_put(task.state)  # on the device once, as the torch rows' tensor
    start = time.perf_counter()
    mppi.command(state)
    compile_s = time.perf_counter() - start
    median, p90, others = time_calls(lambda: mppi.command(state), warmup, calls)
    return median, p90, others, compile_s


def time_tmppi(binary, task, samples):
    """tmppi's median and p90 ms per thread count at K = `samples`, and the longer of the
    round trips between two spinning threads it timed before and after (ns; None from a
    build without them): one `tmppi bench`."""
    out = json.loads(
        subprocess.run(
            [binary, "bench", "--task", task.name, "--samples", str(samples), "--threads", "1,2", "--json"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    times = {r["threads"]: (r["median_ms"], r["p90_ms"]) for r in out["planning"]}
    return times, longest_round_trip(out)


def longest_round_trip(bench):
    """The longer of a `tmppi bench --json` run's two round trips (ns), or None."""
    trips = (bench.get("cross_cpu_round_trip_ns") or {}).values()
    return max((t for t in trips if t is not None), default=None)


def tmppi_beside(task, samples, before, after):
    """tmppi's timing rows at K = `samples` from the runs just before and just after the
    peers' rows of that K: the mean of the two medians, the larger p90, the longest round
    trip."""
    (before, trip_before), (after, trip_after) = before, after
    trips = [t for t in (trip_before, trip_after) if t is not None]
    rows = []
    for threads in sorted(before):
        (b, bp), (a, ap) = before[threads], after[threads]
        median = (b + a) / 2
        print(
            f"  {task.name} K={samples} tmppi {threads}t: median {b:.4f} ms before the peers, {a:.4f} after",
            file=sys.stderr,
            flush=True,
        )
        rows.append(
            {
                "problem": task.name,
                "samples": samples,
                "horizon": task.horizon,
                "implementation": "tmppi",
                "threads": threads,
                "median_ms": median,
                "p90_ms": max(bp, ap),
                "ns_per_sample_step": median * 1e6 / (samples * task.horizon),
                "before_ms": b,
                "after_ms": a,
                "round_trip_ns": max(trips, default=None),
            }
        )
    return rows


def run_timings(tasks, quick, warmup, calls, compile_variant, tmppi=None):
    """Every timing row: problem, K, implementation, threads, ms, compile time; with
    `tmppi` (its binary), tmppi's too, timed just before and just after each K's peers."""
    rows = []
    counts = QUICK_SAMPLE_COUNTS if quick else SAMPLE_COUNTS
    for task in tasks:
        for k in counts[task.name]:
            before = time_tmppi(tmppi, task, k) if tmppi else None
            variants = [("pytorch_mppi", 1, False), ("pytorch_mppi", 2, False)]
            if compile_variant:
                variants.append(("pytorch_mppi+compile", 2, True))
            for name, threads, compiled in variants:
                median, p90, others, compile_s = time_pytorch_mppi(task, k, threads, compiled, warmup, calls)
                rows.append(timing_row(task, k, name, threads, median, p90, compile_s, others))
            median, p90, others = time_numpy(task, k, warmup, calls)
            rows.append(timing_row(task, k, "numpy", 1, median, p90, None, others))
            median, p90, others, compile_s = time_jax(task, k, warmup, calls)
            rows.append(timing_row(task, k, "JAX (jit)", 1, median, p90, compile_s, others))
            torch.set_num_threads(1)
            if tmppi:
                rows += tmppi_beside(task, k, before, time_tmppi(tmppi, task, k))
    return rows


def timing_row(task, samples, name, threads, median, p90, compile_s, others):
    """A timing row, printed as it is measured (so a long run shows progress).

    `others` is the share of the cores that other processes used meanwhile.
    """
    row = {
        "problem": task.name,
        "samples": samples,
        "horizon": task.horizon,
        "implementation": name,
        "threads": threads,
        "median_ms": median,
        "p90_ms": p90,
        "ns_per_sample_step": median * 1e6 / (samples * task.horizon),
        "others_cpu_share": others,
    }
    if compile_s is not None:
        row["compile_s"] = compile_s
    extra = f", first call (compile) {compile_s:.2f} s" if compile_s is not None else ""
    print(
        f"  {task.name} K={samples} {name} {threads}t: median {median:.3f} ms, p90 {p90:.3f} ms{extra}, "
        f"other processes {100 * others:.0f}% of the CPUs",
        file=sys.stderr,
        flush=True,
    )
    return row


# --------------------------------------------------------------------------- report


def ours_rows(path):
    """tmppi's planning rows from `tmppi bench --json`, as timing rows."""
    with open(path) as f:
        data = json.load(f)
    trip = longest_round_trip(data)
    rows = []
    for r in data["planning"]:
        rows.append(
            {
                "problem": r["problem"],
                "samples": r["samples"],
                "horizon": r["horizon"],
                "implementation": "tmppi",
                "threads": r["threads"],
                "median_ms": r["median_ms"],
                "p90_ms": r["p90_ms"],
                "ns_per_sample_step": r["ns_per_sample_step"],
                "round_trip_ns": trip,
            }
        )
    return rows


def markdown_table(peer_rows, tmppi_rows):
    """One table: every problem, K, implementation and thread count.

    "× vs tmppi, same threads" is the peer's median over tmppi's median at the same
    thread count (numpy and JAX, single-threaded, against tmppi on 1 thread); "× vs tmppi best"
    is over tmppi's fastest thread count.
    """
    ours = {(r["problem"], r["samples"], r["threads"]): r["median_ms"] for r in tmppi_rows}
    order = {"tmppi": 0, "pytorch_mppi": 1, "pytorch_mppi+compile": 2, "numpy": 3, "JAX (jit)": 4}
    # The (problem, K) pairs the peers were timed at; all of tmppi's when none were.
    measured = peer_rows or tmppi_rows
    keys = sorted({(r["problem"], r["samples"]) for r in measured}, key=lambda x: (TASKS.index(x[0]), x[1]))
    lines = [
        "| problem | K | H | implementation | threads | median ms | p90 ms | ns per sample-step "
        "| × vs tmppi, same threads | × vs tmppi best | others' CPU |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for problem, k in keys:
        rows = [r for r in tmppi_rows + peer_rows if r["problem"] == problem and r["samples"] == k]
        rows.sort(key=lambda r: (order.get(r["implementation"], 9), r["threads"]))
        best = min((ours[key] for key in ours if key[:2] == (problem, k)), default=None)
        for r in rows:
            same = ratio = "—"
            if r["implementation"] != "tmppi":
                mine = ours.get((problem, k, r["threads"]))
                if mine:
                    same = f"{r['median_ms'] / mine:.1f}×"
                if best:
                    ratio = f"{r['median_ms'] / best:.1f}×"
            name = r["implementation"]
            others = f"{100 * r['others_cpu_share']:.0f}%" if "others_cpu_share" in r else "—"
            if "compile_s" in r:
                name += f" (compile {r['compile_s']:.1f} s)"
            lines.append(
                f"| {problem} | {k} | {r['horizon']} | {name} | {r['threads']} | {r['median_ms']:.3f} "
                f"| {r['p90_ms']:.3f} | {r['ns_per_sample_step']:.1f} | {same} | {ratio} | {others} |"
            )
    return "\n".join(lines)


def round_trip_note(tmppi_rows):
    """A line on the round trips between two spinning threads that tmppi's timings saw
    (the longest per K): where they are long, the host runs the two CPUs far apart and
    tmppi's 2-thread rows (and so "× vs tmppi best") lose much of their gain. Empty
    without tmppi rows."""
    if not tmppi_rows:
        return ""
    trips = {(r["problem"], r["samples"]): r.get("round_trip_ns") for r in tmppi_rows}
    timed = {key: t for key, t in trips.items() if t is not None}
    if not timed:
        return (
            "\nRound trips between two threads: none in tmppi's rows (a build from before "
            "they were timed, or tmppi timed on one thread only)."
        )
    if len(set(timed.values())) == 1:
        listed = f"{next(iter(timed.values())):.0f} ns (one `tmppi bench` run)"
    else:
        order = sorted(timed, key=lambda key: (TASKS.index(key[0]), key[1]))
        listed = ", ".join(f"{p} K = {k}: {timed[(p, k)]:.0f} ns" for p, k in order)
    return (
        f"\nRound trips between two threads spinning on one atomic, timed by `tmppi bench` "
        f"around tmppi's rows (the longer of before and after): {listed}. Short where the "
        "host runs the two CPUs close, several times longer where it runs them far apart, "
        "and then two threads give tmppi far less (docs/performance.md, \"The host's modes\")."
    )


def machine_info():
    """CPU model, cores, load, versions and the repository commit."""
    model = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        commit = subprocess.run(
            ["git", "-C", here, "describe", "--always", "--dirty"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "pytorch_mppi": metadata.version("pytorch_mppi"),
        "jax": jax.__version__,
        "commit": commit,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--export", required=True, help="folder written by `tmppi bench --export`")
    parser.add_argument("--ours", help="the JSON printed by `tmppi bench --json`")
    parser.add_argument(
        "--tmppi",
        help="tmppi's binary: time it beside each K's peers (a `tmppi bench` just before "
        "and just after them, the mean of the two medians in the table) instead of "
        "taking --ours' rows",
    )
    parser.add_argument("--json-out", help="write every number to this file")
    parser.add_argument("--quick", action="store_true", help="two K per task, 10 calls after 2 warm-up calls")
    parser.add_argument("--tasks", default="nav2d,racing", help="comma-separated, default nav2d,racing")
    parser.add_argument("--calls", type=int, help="timed calls per setting (default 50, quick 10)")
    parser.add_argument("--warmup", type=int, help="warm-up calls per setting (default 5, quick 2)")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile variant")
    parser.add_argument("--check-only", action="store_true", help="only the cross-check")
    args = parser.parse_args()

    info = machine_info()
    print(
        f"machine: {info['cpu']}, {info['cores']} cores, load {info['load_average'][0]:.2f}; "
        f"Python {info['python']}, torch {info['torch']}, numpy {info['numpy']}, "
        f"pytorch_mppi {info['pytorch_mppi']}, jax {info['jax']}; commit {info['commit']}\n"
    )
    names = [n for n in args.tasks.split(",") if n]
    tasks = [load_task(args.export, n) for n in names]

    checks = [crosscheck(t) for t in tasks]
    for c in checks:
        print_crosscheck(c)
    all_passed = all(c["passed"] for c in checks)
    print(f"cross-check: {'PASS' if all_passed else 'FAIL'}\n", flush=True)

    peer_rows, beside = [], []
    if not args.check_only:
        calls = args.calls or (10 if args.quick else 50)
        warmup = args.warmup if args.warmup is not None else (2 if args.quick else 5)
        print(f"timing: {warmup} warm-up calls, then median and p90 of {calls} calls", file=sys.stderr)
        timed = run_timings(tasks, args.quick, warmup, calls, not args.no_compile, args.tmppi)
        peer_rows = [r for r in timed if r["implementation"] != "tmppi"]
        beside = [r for r in timed if r["implementation"] == "tmppi"]
    before_the_peers = ours_rows(args.ours) if args.ours else []
    tmppi_rows = beside or before_the_peers
    tmppi_rows = [r for r in tmppi_rows if r["problem"] in names]
    if peer_rows or tmppi_rows:
        print(markdown_table(peer_rows, tmppi_rows))
        if note := round_trip_note(tmppi_rows):
            print(note)
        print(
            "\n× = the peer's median over tmppi's: same threads compares equal thread counts "
            "(numpy and JAX are single-threaded: against tmppi on 1 thread); best is tmppi's fastest. "
            "others' CPU: the share of the cores that other processes used while the row was "
            "timed (over a few % spoils it, above all the 2-thread rows)."
            + (
                " tmppi's rows: the mean of a `tmppi bench` just before and one just after the "
                "peers of each K, so that both sides are timed in the same minutes."
                if beside
                else " tmppi's rows: its `tmppi bench --json` run before the peers."
            )
        )

    info["load_average_at_end"] = list(os.getloadavg())
    print(f"\nload average at the start {info['load_average'][0]:.2f}, at the end {info['load_average_at_end'][0]:.2f}")

    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(
                {
                    "machine": info,
                    "crosscheck": checks,
                    "peers": peer_rows,
                    "tmppi": tmppi_rows,
                    "tmppi_before_the_peers": before_the_peers if beside else None,
                },
                f,
                indent=2,
            )
            f.write("\n")
    return 0 if all_passed else 1


if __name__ == "__main__":
    sys.exit(main())
