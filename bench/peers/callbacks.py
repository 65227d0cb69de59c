"""The machinery around a model that cannot be traced: tmppi.MPPI's callback path
(`compile=False`) against pytorch_mppi, both with do-nothing models (the dynamics return
the state, the cost zeros), so that only the planners' own work is timed: noise, clamps,
rollout bookkeeping, weights, the mean and the copies across the Python boundary.

    bench/peers/.venv/bin/python bench/peers/callbacks.py [--samples 100,1000,10000]

pytorch_mppi's pendulum settings (H = 15, noise covariance 10, |u| <= 2, lambda = 1), one
thread each (torch.set_num_threads(1); tmppi.MPPI's default); the median ms of a
command over 200 commands (60 at K >= 10000) after 5 untimed ones, the two planners
alternating K by K.
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from pytorch_mppi import MPPI

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "python"))
import tmppi  # noqa: E402  (the repository's, when not installed in the venv)


def median_ms(command, calls: int) -> float:
    for _ in range(5):
        command()
    times = []
    for _ in range(calls):
        started = time.perf_counter()
        command()
        times.append(time.perf_counter() - started)
    return statistics.median(times) * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", default="100,1000,10000")
    args = p.parse_args()
    torch.set_num_threads(1)
    print("| K | tmppi.MPPI, callbacks (ms) | pytorch_mppi (ms) | tmppi / pytorch_mppi |")
    print("|---|---|---|---|")
    for k in (int(s) for s in args.samples.split(",")):
        calls = 200 if k < 10000 else 60
        ours = tmppi.MPPI(lambda x, u: x, lambda x, u: np.zeros(len(x), np.float32), nx=2,
                          noise_sigma=[[10.0]], num_samples=k, horizon=15, u_min=[-2.0],
                          u_max=[2.0], compile=False)
        theirs = MPPI(lambda x, u: x, lambda x, u: torch.zeros(x.shape[0]), 2,
                      torch.tensor([[10.0]]), num_samples=k, horizon=15, lambda_=1.0,
                      u_min=torch.tensor([-2.0]), u_max=torch.tensor([2.0]))
        x, xt = np.zeros(2, np.float32), torch.zeros(2)
        a = median_ms(lambda: ours.command(x), calls)
        b = median_ms(lambda: theirs.command(xt), calls)
        print(f"| {k} | {a:.3f} | {b:.3f} | {a / b:.2f} |")


if __name__ == "__main__":
    main()
