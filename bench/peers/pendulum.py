"""tmppi's pendulum example against pytorch_mppi's own pendulum, at pytorch_mppi's
settings (tests/pendulum.py: H = 15, noise_sigma = 10 (a covariance: sigma = sqrt(10) in
tmppi), lambda = 1, |u| <= 2, U_init = 0, the plan shifted with zeros), from the same
starts: every start with seeds 0..S-1, 200 steps, the summed cost
wrap(theta)^2 + 0.1 thetadot^2 + 0.001 u^2 of the reached states.

    bench/peers/.venv/bin/python bench/peers/pendulum.py [--samples 100,1000] [--starts 20]
        [--seeds 5] [--down] [--python]

Prints, per K, both planners' mean episode cost, the paired difference over the starts
(each start's mean over its seeds; t interval) and how many episodes end upright (the
last 20 states within 0.1 rad). With `--python`, tmppi is `tmppi.MPPI` from Python over
the numpy model, traced into the engine (with `--callbacks` too, called back instead;
the module must be importable: `maturin develop`, or PYTHONPATH=python after it), and
the table adds both planners' mean time per `command` (one thread).
The two cannot give the same bits (other random
numbers, float32 sin against tmppi's branch-free one), so "the same planner" means a
paired difference whose interval contains zero, or is within a fraction of a percent.
"""

import argparse
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from pytorch_mppi import MPPI

REPO = Path(__file__).resolve().parents[2]
DT = 0.05


def dynamics(state, u):
    """gym Pendulum-v1, theta = 0 upright (pytorch_mppi tests/pendulum.py)."""
    th, thdot = state[:, 0:1], state[:, 1:2]
    u = torch.clamp(u, -2.0, 2.0)
    newthdot = torch.clamp(thdot + (15.0 * torch.sin(th) + 3.0 * u) * DT, -8.0, 8.0)
    return torch.cat((th + newthdot * DT, newthdot), dim=1)


def wrap(x):
    return ((x + math.pi) % (2 * math.pi)) - math.pi


def running_cost(state, action):
    return wrap(state[:, 0]) ** 2 + 0.1 * state[:, 1] ** 2


def numpy_dynamics(state, u):
    """The same pendulum in numpy float32, for tmppi.MPPI."""
    th, thdot = state[:, 0], state[:, 1]
    u = np.clip(u[:, 0], -2.0, 2.0)
    newthdot = np.clip(thdot + (15.0 * np.sin(th) + 3.0 * u) * DT, -8.0, 8.0)
    return np.stack([th + newthdot * DT, newthdot], axis=1)


def numpy_running_cost(state, action):
    th = ((state[:, 0] + np.pi) % (2 * np.pi)) - np.pi
    return th ** 2 + 0.1 * state[:, 1] ** 2


def python_episode(start, seed, samples, compile=True):
    """An episode with tmppi.MPPI at pytorch_mppi's settings, traced (`compile`) or
    called back; (cost, upright, ms/step)."""
    import tmppi

    mppi = tmppi.MPPI(numpy_dynamics, numpy_running_cost, 2, [[10.0]], num_samples=samples,
                      horizon=15, lambda_=1.0, u_min=[-2.0], u_max=[2.0], seed=seed,
                      compile=compile)
    x = np.array([start], dtype=np.float32)
    cost, upright, planning = 0.0, True, 0.0
    for step in range(200):
        started = time.perf_counter()
        u = np.clip(mppi.command(x[0]), -2.0, 2.0).reshape(1, 1)
        planning += time.perf_counter() - started
        x = numpy_dynamics(x, u).astype(np.float32)
        cost += float(numpy_running_cost(x, u)[0]) + 0.001 * float(u[0, 0]) ** 2
        if step >= 180:
            upright &= abs(wrap(float(x[0, 0]))) < 0.1
    return cost, upright, planning * 1e3 / 200


def torch_episode(start, seed, samples):
    """An episode with pytorch_mppi; (cost, upright, ms per command)."""
    torch.manual_seed(seed)
    mppi = MPPI(dynamics, running_cost, 2, torch.tensor(10.0), num_samples=samples,
                horizon=15, lambda_=1.0, u_min=torch.tensor([-2.0]),
                u_max=torch.tensor([2.0]), U_init=torch.zeros(15, 1))
    x = torch.tensor([start], dtype=torch.float32)
    cost, upright, planning = 0.0, True, 0.0
    for step in range(200):
        started = time.perf_counter()
        u = mppi.command(x[0]).reshape(1, 1).clamp(-2.0, 2.0)
        planning += time.perf_counter() - started
        x = dynamics(x, u)
        cost += float(running_cost(x, u)[0]) + 0.001 * float(u[0, 0]) ** 2
        if step >= 180:
            upright &= abs(wrap(float(x[0, 0]))) < 0.1
    return cost, upright, planning * 1e3 / 200


def interval(diffs):
    """Mean and 95% t half-width."""
    n = len(diffs)
    mean = statistics.fmean(diffs)
    if n < 2:
        return mean, float("nan")
    t = {5: 2.776, 10: 2.262, 20: 2.093, 30: 2.045}.get(n, 1.96 if n > 30 else 2.1)
    return mean, t * statistics.stdev(diffs) / math.sqrt(n)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", default="100,1000")
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--down", action="store_true",
                    help="start hanging down (theta = pi + U[-0.2, 0.2]), where the planners "
                         "have to pump: the harder, more telling case")
    ap.add_argument("--python", action="store_true",
                    help="tmppi is tmppi.MPPI over the numpy model, not the Rust example")
    ap.add_argument("--callbacks", action="store_true",
                    help="with --python: call the numpy model back instead of tracing it")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(12345)
    if args.down:
        starts = [(math.pi + float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-1, 1)))
                  for _ in range(args.starts)]
        where = "hanging-down starts (theta ~ pi + U[-0.2, 0.2]"
    else:
        starts = [(float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(-1, 1)))
                  for _ in range(args.starts)]
        where = "random starts (theta ~ U[-pi, pi]"
    if not args.python:
        subprocess.run(["cargo", "build", "--release", "-q", "-p", "tmppi", "--example",
                        "pendulum"], cwd=REPO, check=True)
    binary = REPO / "target" / "release" / "examples" / "pendulum"
    with tempfile.NamedTemporaryFile("w", suffix=".csv", delete=False) as f:
        f.write("".join(f"{th!r},{om!r}\n" for th, om in starts))
        starts_file = f.name
    ours_name = "tmppi.MPPI (numpy)" if args.python else "tmppi"
    print(f"{args.starts} {where}, thetadot ~ U[-1, 1], numpy seed 12345) x {args.seeds} "
          f"seeds, 200 steps\n")
    timing = " | ms per command, pytorch_mppi / tmppi" if args.python else ""
    print(f"| K | pytorch_mppi mean cost | {ours_name} mean cost | tmppi − pytorch_mppi, paired "
          f"over starts (95% CI) | upright, pytorch_mppi / tmppi{timing} |")
    print("|---|---|---|---|---|" + ("---|" if args.python else ""))
    for k in (int(s) for s in args.samples.split(",")):
        if args.python:
            ours = {(i, s): python_episode(starts[i], s, k, not args.callbacks)
                    for i in range(args.starts) for s in range(args.seeds)}
        else:
            out = subprocess.run([str(binary), str(k), "--starts", starts_file, "--seeds",
                                  str(args.seeds)], check=True, capture_output=True,
                                 text=True).stdout
            ours = {}
            for line in out.splitlines()[1:]:
                i, seed, cost, up = line.split(",")
                ours[(int(i), int(seed))] = (float(cost), up == "1", float("nan"))
        theirs = {(i, s): torch_episode(starts[i], s, k)
                  for i in range(args.starts) for s in range(args.seeds)}
        per_start = lambda d, i: statistics.fmean(d[(i, s)][0] for s in range(args.seeds))
        diffs = [per_start(ours, i) - per_start(theirs, i) for i in range(args.starts)]
        mean, half = interval(diffs)
        a = statistics.fmean(r[0] for r in theirs.values())
        b = statistics.fmean(r[0] for r in ours.values())
        ups = (sum(r[1] for r in theirs.values()), sum(r[1] for r in ours.values()))
        ms = ""
        if args.python:
            t = statistics.median(r[2] for r in theirs.values())
            o = statistics.median(r[2] for r in ours.values())
            ms = f" {t:.2f} / {o:.2f} ({t / o:.1f}×) |"
        print(f"| {k} | {a:.2f} | {b:.2f} | {mean:+.2f} ± {half:.2f} ({100 * mean / a:+.2f}%) | "
              f"{ups[0]} / {ups[1]} of {len(theirs)} |{ms}", flush=True)
    Path(starts_file).unlink()


if __name__ == "__main__":
    sys.exit(main())
