#!/usr/bin/env python3
"""Real circuits for the racing task: TUMFTM/racetrack-database's centre-lines as tmppi
track files, changed only by resampling.

    python3 bench/circuits/prepare.py RACETRACK_DATABASE OUT_DIR [--spacing 0.5]

RACETRACK_DATABASE is a checkout of https://github.com/TUMFTM/racetrack-database (its
tracks/NAME.csv files, header x_m,y_m,w_tr_right_m,w_tr_left_m; not committed here).
Each circuit is written to OUT_DIR/NAME.csv in the same convention: a closing point
equal to the first dropped, then resampled at equal arc length about `--spacing` metres
apart along the closed centripetal Catmull-Rom spline through every given point (the
widths interpolated linearly), in metres as given. The spline passes through the data;
it only spreads the kinks of the 1 m polylines (up to 26° at one point, which a lane
field cannot follow) over the spans beside them. No scaling and no smoothing: `tmppi`
races a track file at the smallest scale at which its
tightest corner fits the lane (it prints the scale; `--track-scale` overrides it), on a
map fitted to it. A circuit that cannot be read is named and the others are written.
Pure Python, no packages.

    for f in OUT_DIR/*.csv; do tmppi run --task racing --track "$f"; done
"""

import argparse
import csv
import math
import os
import pathlib
import sys
import tempfile

HEADER = ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"]


def read(path):
    """The rows of a racetrack-database CSV: four finite numbers each."""
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    points = []
    for line, r in enumerate(rows, 2):
        if len(r) != 4:
            raise ValueError(f"{path}: row {line}: {len(r)} cells, expected 4")
        values = [float(x) for x in r]
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"{path}: row {line}: not finite: {r}")
        points.append(values)
    if len(points) >= 2 and points[0][:2] == points[-1][:2]:
        points.pop()
    if len(points) < 4:
        raise ValueError(f"{path}: {len(points)} points, at least 4 needed")
    return points


def catmull_rom(points, per_segment=20):
    """The closed centripetal Catmull-Rom spline through every point (x, y; the widths
    linear), `per_segment` points on each span: it passes through the data and spreads
    a kink between two points over the spans beside it."""
    n = len(points)
    out = []
    for i in range(n):
        p0, p1, p2, p3 = (points[(i + k) % n] for k in (-1, 0, 1, 2))
        # Knot intervals: the square root of the chords (centripetal).
        d = [max(math.dist(a[:2], b[:2]) ** 0.5, 1e-9) for a, b in ((p0, p1), (p1, p2), (p2, p3))]
        t0, t1 = 0.0, d[0]
        t2, t3 = t1 + d[1], t1 + d[1] + d[2]
        for j in range(per_segment):
            u = j / per_segment
            t = t1 + u * (t2 - t1)

            def lerp(a, b, ta, tb):
                w = (t - ta) / (tb - ta)
                return [a[k] + w * (b[k] - a[k]) for k in range(2)]

            a1, a2, a3 = lerp(p0, p1, t0, t1), lerp(p1, p2, t1, t2), lerp(p2, p3, t2, t3)
            b1, b2 = lerp(a1, a2, t0, t2), lerp(a2, a3, t1, t3)
            c = lerp(b1, b2, t1, t2)
            widths = [p1[k] + u * (p2[k] - p1[k]) for k in (2, 3)]
            out.append(c + widths)
    return out


def resample(points, spacing):
    """The closed polyline at equal arc length, about `spacing` apart (all columns
    interpolated linearly); point 0 stays the first given point."""
    n = len(points)
    seg = [math.dist(points[i][:2], points[(i + 1) % n][:2]) for i in range(n)]
    total = sum(seg)
    count = max(4, round(total / spacing))
    out, i, walked = [], 0, 0.0
    for j in range(count):
        target = total * j / count
        while walked + seg[i] < target:
            walked += seg[i]
            i += 1
        t = (target - walked) / seg[i] if seg[i] > 0 else 0.0
        a, b = points[i], points[(i + 1) % n]
        out.append([a[k] + t * (b[k] - a[k]) for k in range(4)])
    return out, total


def write(path, points):
    """Writes the track file through a temporary file in the same folder, renamed."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write("# " + ",".join(HEADER) + "\n")
            for p in points:
                f.write(",".join(f"{v:.4f}" for v in p) + "\n")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("database", type=pathlib.Path, help="a racetrack-database checkout")
    p.add_argument("out", type=pathlib.Path, help="the folder for the track files")
    p.add_argument("--spacing", type=float, default=0.5, help="resampling (m, default 0.5)")
    args = p.parse_args()
    if not (math.isfinite(args.spacing) and args.spacing > 0):
        p.error(f"--spacing must be a positive number of metres, not {args.spacing}")
    tracks = args.database / "tracks"
    sources = sorted(tracks.glob("*.csv"))
    if not sources:
        p.error(f"{tracks} holds no NAME.csv: give a checkout of TUMFTM/racetrack-database")
    args.out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for source in sources:
        try:
            points, length = resample(catmull_rom(read(source)), args.spacing)
        except (OSError, ValueError) as e:
            print(f"skipped {source.name}: {e}", file=sys.stderr)
            failed += 1
            continue
        write(args.out / source.name, points)
        print(f"{source.stem:16s} {length:7.0f} m, {len(points)} points")
    print(f"{len(sources) - failed} of {len(sources)} circuits in {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
