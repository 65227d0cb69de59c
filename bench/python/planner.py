#!/usr/bin/env python3
"""The built-in planner through Python against `tmppi bench`, side by side.

    python bench/python/planner.py [--rounds 3]          (in the venv where tmppi is installed)

For navigation (K = 50, 500) and racing (K = 5000, 10000), one thread, on the first
evaluation map (seed 1000000) as `tmppi bench` plans it: the median time of
`planner.command(env)` seen from Python (the binding, the cost update and the planning
step; 10 warm-up steps, then 60 timed, the env stepped in closed loop), against `tmppi
bench --threads 1`'s median planning step. Rounds alternate the two, so that a noisy
machine disturbs both alike; the table gives each round's ratio, their median, and the
ratio of the two medians over rounds.
"""

import argparse
import json
import pathlib
import platform
import statistics
import subprocess
import time

import tmppi

ROOT = pathlib.Path(__file__).resolve().parents[2]
SETTINGS = [("nav2d", 50), ("nav2d", 500), ("racing", 5000), ("racing", 10000)]


def python_median_ms(task, samples, steps=60, warmup=10):
    env = tmppi.make(task)
    env.reset(seed=1_000_000)
    planner = tmppi.Planner(env, samples=samples, threads=1)
    planner.reset(0)
    times = []
    for i in range(warmup + steps):
        started = time.perf_counter()
        u = planner.command(env)
        elapsed = time.perf_counter() - started
        if i >= warmup:
            times.append(elapsed * 1e3)
        _, _, terminated, truncated, _ = env.step(u)
        if terminated or truncated:
            env.reset(seed=1_000_000)
    return statistics.median(times)


def bench_medians_ms(binary):
    out = subprocess.run(
        [str(binary), "bench", "--threads", "1", "--steps", "60", "--json"],
        capture_output=True, text=True, check=True,
    ).stdout
    rows = json.loads(out)["planning"]
    return {(r["problem"], r["samples"]): r["median_ms"] for r in rows}


def cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--bin", type=pathlib.Path, default=ROOT / "target" / "release" / "tmppi")
    args = p.parse_args()
    ratios = {s: [] for s in SETTINGS}
    seen = {s: [] for s in SETTINGS}
    for _ in range(args.rounds):
        ours = bench_medians_ms(args.bin)
        for s in SETTINGS:
            py = python_median_ms(*s)
            ratios[s].append(py / ours[s])
            seen[s].append((py, ours[s]))
    print(f"{cpu_name()}, one thread, {args.rounds} rounds\n")
    print("| task | K | Python ms (median of rounds) | tmppi bench ms | ratio per round | median ratio | ratio of the medians |")
    print("|---|---|---|---|---|---|---|")
    for s in SETTINGS:
        py = statistics.median(v[0] for v in seen[s])
        rust = statistics.median(v[1] for v in seen[s])
        per = ", ".join(f"{r:.3f}" for r in ratios[s])
        print(f"| {s[0]} | {s[1]} | {py:.4f} | {rust:.4f} | {per} | {statistics.median(ratios[s]):.3f} | {py / rust:.3f} |")


if __name__ == "__main__":
    main()
