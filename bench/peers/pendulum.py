"""tmppi's pendulum against pytorch_mppi's own pendulum (and a JAX MPPI), at pytorch_mppi's
settings (tests/pendulum.py: H = 15, noise_sigma = 10 (a covariance: sigma = sqrt(10) in
tmppi), lambda = 1, |u| <= 2, U_init = 0, the plan shifted with zeros), from the same
starts: every start with seeds 0..S-1, 200 steps, the summed cost
wrap(theta)^2 + 0.1 thetadot^2 + 0.001 u^2 of the reached states.

    bench/peers/.venv/bin/python bench/peers/pendulum.py [--samples 100,1000] [--starts 20]
        [--seeds 5] [--steps 200] [--down] [--python [--callbacks] | --jax | --time]

Every planner runs in the same numpy float32 pendulum, one thread each (torch's
set_num_threads(1), XLA on one CPU (jax_mppi.py), tmppi.MPPI's default threads = 1, the
Rust example's --threads 1), the starts in rounds: round i runs every planner on
start i, seeds 0..S-1, the planners' order turned by one each round. ms per command is
a command's wall time seen by its caller, the mean over an episode's commands after
the first 5 (a first call traces or compiles); the tables give the median over the
episodes.

The planner set against pytorch_mppi (eager): the Rust example
(crates/tmppi/examples/pendulum.rs, built with cargo) by default; `--python`:
`tmppi.MPPI` over the numpy model, traced into the engine (with `--callbacks`, called
back instead); `--jax`: pytorch_mppi's algorithm in JAX under jax.jit (lax.scan over
the horizon). Printed per K: both planners' mean episode cost, the paired difference
over the starts (each start's mean over its seeds; t interval), how many episodes end
upright (the last 20 states within 0.1 rad) and the ms per command.

`--time`: the timing mode, four planners in the interleaved rounds: tmppi.MPPI traced
(called back with `--callbacks`), the Rust example, JAX (jit) and pytorch_mppi eager;
per K each one's ms per command (median, and the range over episodes), its ratio to
tmppi.MPPI's, its mean cost and its upright count.

tmppi.MPPI comes from the repository's python/ when it is not installed in the venv;
its compiled module python/tmppi/_tmppi.abi3.so must be built first (`maturin develop
--release` in a venv with maturin, as ./scripts/test does in target/py).
The planners cannot give the same bits (other random numbers, float32 sin against
tmppi's branch-free one), so "the same planner" means a paired difference whose
interval contains zero, or is within a fraction of a percent.
"""

import argparse
import functools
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
from scipy import stats

import jax_mppi  # noqa: F401  (XLA_FLAGS, and XLA's threads on one CPU, before jax is used)
import jax
import jax.numpy as jnp
from jax import lax

REPO = Path(__file__).resolve().parents[2]
DT = 0.05
H = 15
SIGMA = math.sqrt(10.0)
UNTIMED = 5  # the first commands of an episode, left out of its ms per command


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
    """The same pendulum in numpy float32, for tmppi.MPPI (and every planner's episode)."""
    th, thdot = state[:, 0], state[:, 1]
    u = np.clip(u[:, 0], -2.0, 2.0)
    newthdot = np.clip(thdot + (15.0 * np.sin(th) + 3.0 * u) * DT, -8.0, 8.0)
    return np.stack([th + newthdot * DT, newthdot], axis=1)


def numpy_running_cost(state, action):
    th = ((state[:, 0] + np.pi) % (2 * np.pi)) - np.pi
    return th ** 2 + 0.1 * state[:, 1] ** 2


# ------------------------------------------------------------------------ planners


def import_tmppi():
    """tmppi: installed in the venv, or the repository's python/ package."""
    try:
        import tmppi
    except ImportError:
        sys.path.insert(0, str(REPO / "python"))
        try:
            import tmppi
        except ImportError as e:
            sys.exit(f"pendulum.py: cannot import tmppi from {REPO / 'python'} ({e}); build its "
                     "module first: `maturin develop --release` in a venv with maturin "
                     "(./scripts/test does it in target/py)")
    return tmppi


def tmppi_planner(samples, seed, compile=True):
    """tmppi.MPPI at pytorch_mppi's settings, traced (`compile`) or called back."""
    mppi = import_tmppi().MPPI(numpy_dynamics, numpy_running_cost, 2, [[10.0]],
                               num_samples=samples, horizon=H, lambda_=1.0, u_min=[-2.0],
                               u_max=[2.0], seed=seed, compile=compile)
    return mppi.command


def torch_planner(samples, seed):
    """pytorch_mppi.MPPI, eager."""
    torch.manual_seed(seed)
    mppi = MPPI(dynamics, running_cost, 2, torch.tensor(10.0), num_samples=samples,
                horizon=H, lambda_=1.0, u_min=torch.tensor([-2.0]),
                u_max=torch.tensor([2.0]), U_init=torch.zeros(H, 1))
    return lambda x: mppi.command(torch.from_numpy(x))


@functools.cache
def jax_step(samples):
    """pytorch_mppi's MPPI.command in JAX, jitted once per K: (U, key, x) -> (U, key, u).

    Shift (U rolled, u_init = 0 appended), noise U + ε clamped to the bounds, the noise
    after the clamp, rollout costs (lax.scan over the horizon) plus pytorch_mppi's
    control cost λ Σ_t U_t Σ⁻¹ ε_t, w = softmax(−(S − min S) / λ), U += Σ_k w_k ε_k.
    """
    lam, sigma_inv = 1.0, 1.0 / SIGMA ** 2

    def step(plan, key, x):
        plan = jnp.roll(plan, -1).at[-1].set(0.0)
        key, noise_key = jax.random.split(key)
        v = jnp.clip(plan[:, None] + SIGMA * jax.random.normal(noise_key, (H, samples)), -2.0, 2.0)
        noise = v - plan[:, None]

        def body(carry, u):
            th, thdot, total = carry
            u = jnp.clip(u, -2.0, 2.0)
            thdot = jnp.clip(thdot + (15.0 * jnp.sin(th) + 3.0 * u) * DT, -8.0, 8.0)
            th = th + thdot * DT
            return (th, thdot, total + wrap(th) ** 2 + 0.1 * thdot ** 2), None

        start = (jnp.full(samples, x[0]), jnp.full(samples, x[1]), jnp.zeros(samples))
        (_, _, costs), _ = lax.scan(body, start, v)
        costs = costs + jnp.sum(plan[:, None] * (lam * noise * sigma_inv), axis=0)
        w = jnp.exp(-(costs - costs.min()) / lam)
        plan = plan + noise @ (w / w.sum())
        return plan, key, plan[0]

    return jax.jit(step)


class JaxPlanner:
    """The JAX MPPI's state between commands: the plan and the random key."""

    def __init__(self, samples, seed):
        self.step = jax_step(samples)
        self.plan, self.key = jnp.zeros(H), jax.random.key(seed)

    def __call__(self, x):
        self.plan, self.key, u = self.step(self.plan, self.key, x)
        return np.asarray(u)


def closed_loop(command, start, steps):
    """An episode in the numpy pendulum: (summed cost, upright over the last 20 states,
    mean ms per command after the first UNTIMED)."""
    x = np.array([start], dtype=np.float32)
    cost, upright, planning = 0.0, True, 0.0
    for step in range(steps):
        started = time.perf_counter()
        u = command(x[0])
        if step >= UNTIMED:
            planning += time.perf_counter() - started
        u = np.clip(np.asarray(u, dtype=np.float32), -2.0, 2.0).reshape(1, 1)
        x = numpy_dynamics(x, u).astype(np.float32)
        cost += float(numpy_running_cost(x, u)[0]) + 0.001 * float(u[0, 0]) ** 2
        if step >= steps - 20:
            upright &= abs(wrap(float(x[0, 0]))) < 0.1
    return cost, upright, planning * 1e3 / max(steps - UNTIMED, 1)


def python_episodes(make):
    """A planner's episodes of one start, one planner per seed, made by make(K, seed)."""
    return lambda start, seeds, samples, steps: [closed_loop(make(samples, s), start, steps)
                                                 for s in range(seeds)]


def rust_episodes(binary, folder):
    """The Rust example's episodes of one start (one process, one thread)."""
    def run(start, seeds, samples, steps):
        starts = Path(folder) / "start.csv"
        starts.write_text(f"{start[0]!r},{start[1]!r}\n")
        out = subprocess.run([str(binary), str(samples), "--threads", "1", "--starts", str(starts),
                              "--seeds", str(seeds), "--steps", str(steps)],
                             check=True, capture_output=True, text=True).stdout
        rows = [line.split(",") for line in out.splitlines()[1:]]
        return [(float(cost), up == "1", float(ms)) for _, _, cost, up, ms in rows]
    return run


def rounds(planners, starts, seeds, samples, steps):
    """{name: {(start, seed): (cost, upright, ms)}}: round i runs every planner on start
    i with seeds 0..S-1, the planners' order turned by one each round."""
    results = {name: {} for name in planners}
    names = list(planners)
    for i, start in enumerate(starts):
        turn = i % len(names)
        for name in names[turn:] + names[:turn]:
            for seed, r in enumerate(planners[name](start, seeds, samples, steps)):
                results[name][(i, seed)] = r
    return results


# ---------------------------------------------------------------------------- report


def interval(diffs):
    """Mean and 95% t half-width."""
    n = len(diffs)
    mean = statistics.fmean(diffs)
    if n < 2:
        return mean, float("nan")
    return mean, stats.t.ppf(0.975, n - 1) * statistics.stdev(diffs) / math.sqrt(n)


def compare_row(k, ours, theirs, starts, seeds):
    """One row of the cost comparison: ours against pytorch_mppi, paired over starts."""
    per_start = lambda d, i: statistics.fmean(d[(i, s)][0] for s in range(seeds))
    diffs = [per_start(ours, i) - per_start(theirs, i) for i in range(starts)]
    mean, half = interval(diffs)
    a = statistics.fmean(r[0] for r in theirs.values())
    b = statistics.fmean(r[0] for r in ours.values())
    ups = (sum(r[1] for r in theirs.values()), sum(r[1] for r in ours.values()))
    t = statistics.median(r[2] for r in theirs.values())
    o = statistics.median(r[2] for r in ours.values())
    return (f"| {k} | {a:.2f} | {b:.2f} | {mean:+.2f} ± {half:.2f} ({100 * mean / a:+.2f}%) | "
            f"{ups[0]} / {ups[1]} of {len(theirs)} | {t:.3g} / {o:.3g} ({t / o:.1f}×) |")


def timing_rows(k, results, reference):
    """The timing mode's rows of one K: every planner's ms per command against the
    reference planner's (tmppi.MPPI)."""
    ref = statistics.median(r[2] for r in results[reference].values())
    lines = []
    for name, episodes in results.items():
        ms = [r[2] for r in episodes.values()]
        median = statistics.median(ms)
        cost = statistics.fmean(r[0] for r in episodes.values())
        ups = sum(r[1] for r in episodes.values())
        lines.append(f"| {k} | {name} | {median:.3g} ({min(ms):.3g}–{max(ms):.3g}) | "
                     f"{median / ref:.2f}× | {cost:.2f} | {ups} of {len(ms)} |")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", default="100,1000")
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200, help="steps per episode (default 200)")
    ap.add_argument("--down", action="store_true",
                    help="start hanging down (theta = pi + U[-0.2, 0.2]), where the planners "
                         "have to pump: the harder, more telling case")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--python", action="store_true",
                      help="tmppi is tmppi.MPPI over the numpy model, not the Rust example")
    mode.add_argument("--jax", action="store_true",
                      help="the JAX MPPI (pytorch_mppi's algorithm under jax.jit) against pytorch_mppi")
    mode.add_argument("--time", action="store_true",
                      help="time tmppi.MPPI, the Rust example, JAX and pytorch_mppi in interleaved rounds")
    ap.add_argument("--callbacks", action="store_true",
                    help="with --python or --time: tmppi.MPPI calls the numpy model back instead of tracing it")
    args = ap.parse_args()
    if args.callbacks and not (args.python or args.time):
        ap.error("--callbacks goes with --python or --time")
    if args.steps <= UNTIMED:
        ap.error(f"--steps must be more than {UNTIMED} (the untimed first commands)")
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

    folder = tempfile.TemporaryDirectory()
    traced = not args.callbacks
    tmppi_name = "tmppi.MPPI (traced)" if traced else "tmppi.MPPI (callbacks)"
    planners = {}
    if args.time:
        planners[tmppi_name] = python_episodes(functools.partial(tmppi_planner, compile=traced))
    if args.time or not (args.python or args.jax):
        subprocess.run(["cargo", "build", "--release", "-q", "-p", "tmppi", "--example",
                        "pendulum"], cwd=REPO, check=True)
        binary = REPO / "target" / "release" / "examples" / "pendulum"
        planners["Rust pendulum"] = rust_episodes(binary, folder.name)
    if args.python:
        planners[tmppi_name] = python_episodes(functools.partial(tmppi_planner, compile=traced))
    if args.jax or args.time:
        planners["JAX (jit)"] = python_episodes(JaxPlanner)
    planners["pytorch_mppi"] = python_episodes(torch_planner)

    print(f"{args.starts} {where}, thetadot ~ U[-1, 1], numpy seed 12345) x {args.seeds} "
          f"seeds, {args.steps} steps; one thread each, interleaved by start\n")
    if args.time:
        print("| K | planner | ms per command: median (range over episodes) | × tmppi.MPPI "
              "| mean cost | upright |")
        print("|---|---|---|---|---|---|")
    else:
        ours_name = next(name for name in planners if name != "pytorch_mppi")
        print(f"| K | pytorch_mppi mean cost | {ours_name} mean cost | {ours_name} − pytorch_mppi, "
              f"paired over starts (95% CI) | upright, pytorch_mppi / {ours_name} | ms per command, "
              f"pytorch_mppi / {ours_name} |")
        print("|---|---|---|---|---|---|")
    for k in (int(s) for s in args.samples.split(",")):
        results = rounds(planners, starts, args.seeds, k, args.steps)
        if args.time:
            print("\n".join(timing_rows(k, results, tmppi_name)), flush=True)
        else:
            print(compare_row(k, results[ours_name], results["pytorch_mppi"], args.starts,
                              args.seeds), flush=True)
    folder.cleanup()


if __name__ == "__main__":
    sys.exit(main())
