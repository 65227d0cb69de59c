#!/usr/bin/env python3
"""What a second thread gives the planning step: `tmppi bench --threads 1,2` at the
given K, ROUNDS times for each binary (alternated, so that two builds compared side by
side see the same minutes), with the load average before each round. Each bench run
interleaves the 1- and 2-thread planners in turns of 10 steps and reports the paired
speed-up (the median over turns of the 1-thread median over the 2-thread one); this
prints, per binary and K, the median and quartiles of that over the rounds, the median
2-thread step, and the median step after a pause (the first of each turn). Each bench
run also times a round trip between two spinning threads before and after its timings
(the longer of the two is the run's); on a virtual machine it moves with where the host
runs the vCPUs, and the speed-up with it, so the speed-up is also given over the rounds
whose round trip stayed short.

    python3 bench/threads.py [--task nav2d] [--samples 200,500,1000] [--rounds 20]
                             [--bin PATH [--bin PATH ...]]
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
p.add_argument("--rounds", type=int, default=20)
p.add_argument("--steps", type=int, default=200)
p.add_argument("--bin", action="append", help="tmppi binaries (default: this checkout's release build)")
args = p.parse_args()
bins = args.bin or [str(ROOT / "target" / "release" / "tmppi")]

# Between the round trips of the development VM's good minutes and those of its others,
# in which two threads give far less (docs/performance.md, "The host's modes").
SHORT_ROUND_TRIP_NS = 200

results, loads = {b: {} for b in bins}, []
for _ in range(args.rounds):
    loads.append(os.getloadavg()[0])
    for b in bins:
        out = subprocess.run(
            [b, "bench", "--task", args.task, "--threads", "1,2", "--samples", args.samples,
             "--steps", str(args.steps), "--json"],
            capture_output=True, text=True, check=True,
        ).stdout
        bench = json.loads(out)
        trips = bench.get("cross_cpu_round_trip_ns") or {}
        trip = max((t for t in trips.values() if t is not None), default=None)
        for r in bench["planning"]:
            if r["threads"] == 2:
                results[b].setdefault(r["samples"], []).append(dict(r, round_trip_ns=trip))


def quartiles(xs):
    q = statistics.quantiles(xs, n=4) if len(xs) > 1 else [xs[0]] * 3
    return q[0], statistics.median(xs), q[2]


cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
print(f"{cpu}, {os.cpu_count()} cores, {args.task}, {args.rounds} rounds, load average before "
      f"the rounds: {min(loads):.2f}–{max(loads):.2f}\n")
print(f"| binary | K | paired speed-up: median (quartiles) | rounds below 1.2× | round trip ns: median (longest) | speed-up where the round trip < {SHORT_ROUND_TRIP_NS} ns: median (rounds) | sections a helper took part in: median (lowest) | 2 threads ms | 2 threads after a pause ms |")
print("|---|---|---|---|---|---|---|---|---|")
for b in bins:
    for k, rows in results[b].items():
        lo, mid, hi = quartiles([r["paired_speedup"] for r in rows])
        ms = statistics.median(r["median_ms"] for r in rows)
        pause = statistics.median(r["after_pause_ms"] for r in rows)
        slow = sum(r["paired_speedup"] < 1.2 for r in rows)
        # Builds before the count have no share.
        shares = [r["helped_share"] for r in rows if r.get("helped_share") is not None]
        helped = f"{statistics.median(shares):.0%} ({min(shares):.0%})" if shares else "–"
        # Builds before the round trip have none.
        trips = [r["round_trip_ns"] for r in rows if r["round_trip_ns"] is not None]
        trip = f"{statistics.median(trips):.0f} ({max(trips):.0f})" if trips else "–"
        short = [r["paired_speedup"] for r in rows
                 if r["round_trip_ns"] is not None and r["round_trip_ns"] < SHORT_ROUND_TRIP_NS]
        in_short = f"{statistics.median(short):.2f} ({len(short)})" if short else "–"
        print(f"| {b} | {k} | {mid:.2f} ({lo:.2f}–{hi:.2f}) | {slow} of {len(rows)} | {trip} | {in_short} | {helped} | {ms:.4f} | {pause:.4f} |")
