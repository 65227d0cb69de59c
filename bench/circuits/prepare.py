#!/usr/bin/env python3
"""Real circuits for the racing task: scale a racetrack-database centre-line to the
80 m map and round its corners, so that the car's 5.2 m lane can follow it.

    python3 bench/circuits/prepare.py RACETRACK_DATABASE/tracks OUT_DIR [--sigma 1.5]

For each tracks/NAME.csv (TUMFTM/racetrack-database, header
x_m,y_m,w_tr_right_m,w_tr_left_m; not committed here) it writes OUT_DIR/NAME.csv in the
same convention: centred, scaled so that the centre-line plus the lane half-width fits
[-40, 40] m with `--margin` to spare, resampled every 0.5 m and smoothed by a circular
Gaussian of `--sigma` metres along the track (the widths are kept as given; tmppi reads
but does not use them). The circuits are changed by this: the scale is printed, and a
circuit whose hairpins are still tighter than the lane allows is refused by `tmppi`'s
track checks, which name the place. Pure Python, no packages.
"""

import argparse
import csv
import math
import pathlib

MAP_HALF_SIZE = 40.0
LANE_HALF_WIDTH = 2.6


def read(path):
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    return [(float(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in rows]


def resample(points, spacing):
    """The closed polyline `points` at equal arc length, about `spacing` apart."""
    n = len(points)
    seg = [math.dist(points[i][:2], points[(i + 1) % n][:2]) for i in range(n)]
    total = sum(seg)
    count = max(8, round(total / spacing))
    out, i, walked = [], 0, 0.0
    for j in range(count):
        target = total * j / count
        while walked + seg[i] < target:
            walked += seg[i]
            i += 1
        t = (target - walked) / seg[i] if seg[i] > 0 else 0.0
        a, b = points[i], points[(i + 1) % n]
        out.append(tuple(a[k] + t * (b[k] - a[k]) for k in range(4)))
    return out, total / count


def smooth(points, sigma_points):
    """A circular Gaussian moving average of `sigma_points` points."""
    if sigma_points <= 0:
        return points
    half = int(math.ceil(3 * sigma_points))
    kernel = [math.exp(-0.5 * (d / sigma_points) ** 2) for d in range(-half, half + 1)]
    norm = sum(kernel)
    n = len(points)
    return [
        tuple(
            sum(w * points[(i + d) % n][k] for w, d in zip(kernel, range(-half, half + 1))) / norm
            for k in range(4)
        )
        for i in range(n)
    ]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("tracks", type=pathlib.Path, help="racetrack-database's tracks/ folder")
    p.add_argument("out", type=pathlib.Path)
    p.add_argument("--sigma", type=float, default=1.5, help="smoothing (m, after scaling)")
    p.add_argument("--margin", type=float, default=1.0, help="room left at the map's edge (m)")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for path in sorted(args.tracks.glob("*.csv")):
        raw = read(path)
        cx = sum(q[0] for q in raw) / len(raw)
        cy = sum(q[1] for q in raw) / len(raw)
        reach = max(max(abs(q[0] - cx), abs(q[1] - cy)) for q in raw)
        scale = (MAP_HALF_SIZE - LANE_HALF_WIDTH - args.margin) / reach
        scaled = [((q[0] - cx) * scale, (q[1] - cy) * scale, q[2] * scale, q[3] * scale) for q in raw]
        even, spacing = resample(scaled, 0.5)
        smoothed = smooth(even, args.sigma / spacing)
        with open(args.out / path.name, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"])
            w.writerows([f"{v:.4f}" for v in q] for q in smoothed)
        length = sum(math.dist(smoothed[i][:2], smoothed[(i + 1) % len(smoothed)][:2]) for i in range(len(smoothed)))
        print(f"{path.stem}: scale {scale:.4f}, {length:.0f} m of centre-line")


if __name__ == "__main__":
    main()
