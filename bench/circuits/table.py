#!/usr/bin/env python3
"""The circuit tables of docs/results.md from bench/circuits/run.sh's folder.

    python3 bench/circuits/table.py OUT > tables.md

For each evaluation folder under OUT/eval-builtin and OUT/eval-circuits: the circuit's
scale and lap (from the evaluation's recorded task), the successes and mean cost of
MPPI, MPPI+shift and the learned method of the verdict at the smallest K without
moving obstacles (by_samples.csv), and the verdict at equal wall-clock (verdict.json).
Pure Python, no packages.
"""

import csv
import json
import pathlib
import sys


def load(folder):
    request = json.loads((folder / "finished.json").read_text())["request"]
    track = request["task_config"]["track"]
    verdict = json.loads((folder / "verdict.json").read_text())
    with open(folder / "by_samples.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["moving_obstacles"] == "0"]
    return track, verdict, rows


def cell(rows, method, k):
    for r in rows:
        if r["method"] == method and int(r["samples"]) == k:
            cost = float(r["mean_cost"]) if r["mean_cost"] not in ("", "NaN", "nan") else None
            text = f"{r['successes']}/{r['episodes']}"
            return text + (f", {cost:.0f}" if cost is not None else ", —")
    return "—"


def table(title, folders):
    lines = [
        f"### {title}",
        "",
        "| circuit | scale | lap (m) | MPPI | MPPI+shift | learned | learned step (ms) "
        "| matched K: MPPI, MPPI+shift | vs the better matched baseline: paired cost | pays? |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    pays = judged = 0
    for folder in folders:
        track, v, rows = load(folder)
        cm, verdict = v["compute_match"], v["verdict"]
        method = cm["method"]
        k = verdict["samples"] if verdict else min(int(r["samples"]) for r in rows)

        def matched(m):
            return f"{m['samples']}" + ("" if m["fits"] else " (none fits)")

        if verdict:
            d = verdict["cost"]["difference"]
            half = d["half_width"]
            paired = (
                f"{d['mean']:+.0f} ± {half:.0f} ({d['n']} pairs) vs {verdict['baseline']}"
                if d["n"] >= 2 and half is not None
                else f"{d['n']} pairs vs {verdict['baseline']}"
            )
            judged += 1
            pays += verdict["pays_for_itself"]
            said = "**yes**" if verdict["pays_for_itself"] else "no"
        else:
            paired, said = "—", "—"
        lines.append(
            f"| {folder.name} | {track['scale']:.3g} | {track['length_m']:.0f} "
            f"| {cell(rows, 'MPPI', k)} | {cell(rows, 'MPPI+shift', k)} "
            f"| {method}: {cell(rows, method, k)} | {cm['method_ms']:.3f} "
            f"| {matched(cm['mppi'])}, {matched(cm['shift'])} | {paired} | {said} |"
        )
    lines += [
        "",
        f"The learned warm start pays for itself at equal wall-clock on {pays} of "
        f"{judged} circuits.",
        "",
    ]
    return "\n".join(lines)


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = pathlib.Path(sys.argv[1])
    for sub, title in [
        ("eval-builtin", "The reproduction's models (trained on the built-in track) on every circuit"),
        ("eval-circuits", "The teacher's model trained on 16 circuits, on the 8 held out"),
    ]:
        folders = sorted(p for p in (out / sub).glob("*") if (p / "verdict.json").exists())
        if folders:
            print(table(title, folders))


if __name__ == "__main__":
    main()
