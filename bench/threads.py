#!/usr/bin/env python3
"""What a second thread gives the planning step: `tmppi bench --threads 1,2` at the
given K, ROUNDS times (a noisy machine changes speed between rounds, so each round's
ratio compares two timings taken seconds apart), with the load average before each
round. Prints a Markdown table: per K, each round's 1-thread / 2-thread median, the
ratios and their median.

    python3 bench/threads.py [--task nav2d] [--samples 200,500,1000] [--rounds 5]
"""

import argparse
import json
import os
import pathlib
import statistics
import subprocess

ROOT = pathlib.Path(__file__).resolve().parents[1]

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--task", default="nav2d")
p.add_argument("--samples", default="200,500,1000")
p.add_argument("--rounds", type=int, default=5)
p.add_argument("--steps", type=int, default=200)
p.add_argument("--bin", default=str(ROOT / "target" / "release" / "tmppi"))
args = p.parse_args()

ratios, loads = {}, []
for _ in range(args.rounds):
    loads.append(os.getloadavg()[0])
    out = subprocess.run(
        [args.bin, "bench", "--task", args.task, "--threads", "1,2", "--samples", args.samples,
         "--steps", str(args.steps), "--json"],
        capture_output=True, text=True, check=True,
    ).stdout
    rows = json.loads(out)["planning"]
    ms = {(r["samples"], r["threads"]): r["median_ms"] for r in rows}
    for k in sorted({r["samples"] for r in rows}):
        ratios.setdefault(k, []).append((ms[(k, 1)], ms[(k, 2)]))

cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
print(f"{cpu}, {os.cpu_count()} cores, {args.task}, {args.rounds} rounds, "
      f"load average before each round: {', '.join(f'{l:.2f}' for l in loads)}\n")
print("| K | 1 thread ms | 2 threads ms | speed-up per round | median speed-up |")
print("|---|---|---|---|---|")
for k, pairs in ratios.items():
    one = statistics.median(a for a, _ in pairs)
    two = statistics.median(b for _, b in pairs)
    per = [a / b for a, b in pairs]
    print(f"| {k} | {one:.4f} | {two:.4f} | {', '.join(f'{r:.2f}' for r in per)} | {statistics.median(per):.2f} |")
