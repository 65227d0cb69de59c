"""The worked examples' one script body: a `tmppi.Task`'s whole path, from its model to
its learned warm start judged at equal wall-clock (pendulum_task.py, goal_task.py).

`main(task, doc, name, collect_samples)` reads the command line (--out, --maps,
--episodes, --samples, --collect-samples, --epochs, --no-teacher), collects MPPI's
plans and, unless --no-teacher, a strong teacher's labels, trains a model on each,
evaluates them against MPPI and MPPI+shift, and prints where everything went and the
report's verdict lines.
"""

import argparse
import pathlib
import time
from typing import Callable

import tmppi


def verdicts(report: str) -> list[str]:
    """The report's verdict lines."""
    return [line for line in report.splitlines() if "Verdict" in line]


def main(task: Callable[[int], tmppi.Task], doc: str, name: str, collect_samples: int) -> None:
    """The whole path for the task `task(K)` (K the collection's), `doc` the script's
    docstring, `name` its default folder under runs/."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs") / name)
    parser.add_argument("--maps", type=int, default=200, help="training episodes")
    parser.add_argument("--episodes", type=int, default=100, help="held-out episodes")
    parser.add_argument("--samples", type=int, nargs="+", default=[50, 100, 200],
                        help="K of the evaluation")
    parser.add_argument("--collect-samples", type=int, default=collect_samples,
                        help="K of the collection")
    parser.add_argument("--epochs", type=int, default=None, help="at most (60 unless given)")
    parser.add_argument("--no-teacher", action="store_true",
                        help="without the strong teacher's labels and model")
    args = parser.parse_args()

    chosen = task(args.collect_samples)
    started = time.time()
    data = tmppi.collect(chosen, out=args.out / "data", maps=args.maps)
    print(f"dataset: {data.path} ({len(data)} examples of {args.maps} episodes)")
    model = tmppi.train(data, out=args.out / "model", epochs=args.epochs)
    print(f"model: {model.path} (best validation loss {model.card['best_validation_loss']:.4f}"
          f" against {model.card['mean_baseline_loss']:.4f} for the mean)")
    teacher_model = None
    if not args.no_teacher:
        teacher_data = tmppi.collect(chosen, out=args.out / "data-teacher", maps=args.maps,
                                     teacher=True)
        print(f"teacher's dataset: {teacher_data.path} ({len(teacher_data)} examples)")
        teacher_model = tmppi.train(teacher_data, out=args.out / "model-teacher",
                                    epochs=args.epochs)
        print(f"teacher's model: {teacher_model.path} (best validation loss "
              f"{teacher_model.card['best_validation_loss']:.4f})")
    ev = tmppi.evaluate(chosen, model, teacher_model=teacher_model, out=args.out / "eval",
                        episodes=args.episodes, samples=args.samples)
    print(f"report: {ev.path / 'report.md'} ({time.time() - started:.0f} s in all)")
    for line in verdicts(ev.report):
        print(line)
