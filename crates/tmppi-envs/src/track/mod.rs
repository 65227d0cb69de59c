//! # The racing track
//!
//! The autonomous-racing task drives a car round a closed track: the built-in track on
//! the spec's square map [−[`MAP_HALF_SIZE`], [`MAP_HALF_SIZE`]]² (metres), a track file
//! on the map fitted to it ([`Track::fitted_map`]: its bounding box and [`MAP_MARGIN`]).
//! A track is its centre-line, a closed polyline resampled at equal arc length (about
//! [`RESAMPLE_SPACING`] apart); the car is on the track where its distance to the
//! centre-line is at most [`LANE_HALF_WIDTH`].
//!
//! A track file's scale, unless given, is the smallest at which a car can follow it
//! ([`Track::fitted_scale`]): its tightest corner has radius [`MIN_RADIUS`].
//!
//! Tracks come from a CSV file in the racetrack-database convention (header
//! `x_m,y_m,w_tr_right_m,w_tr_left_m`, one point a row; the widths are read but not
//! used), or from [`Track::builtin`], a serpentine of straights and 8 m arcs generated
//! in code. Every source goes through the same processing: the points are centred on
//! their mean, multiplied by a `scale`, resampled and checked to be drivable.
//!
//! ```text
//! let track = Track::builtin();
//! let ahead = track.nearest_ahead([x, y], progress, track.index_offset(5.0));
//! let off_track = track.distance_to_centreline([x, y]) > LANE_HALF_WIDTH;
//! ```

use crate::Real;

mod build;
mod builtin;
mod csv;
pub(crate) use csv::read_csv_file;
mod error;

pub use error::TrackError;

/// Half the width of the drivable lane, in metres: a position is on the track where
/// its distance to the centre-line is at most this.
pub const LANE_HALF_WIDTH: Real = 2.6;

/// Half the side of the built-in track's square map, in metres: the map is [−40, 40]².
pub const MAP_HALF_SIZE: Real = 40.0;

/// A track file's map reaches this far beyond its centre-line's bounding box (m): the
/// lane, the band of obstacles along it (8 m) and room to spare.
pub const MAP_MARGIN: Real = 10.0;

/// The arc length between resampled centre-line points, in metres (the actual spacing
/// is the track length divided by the nearest whole number of such steps).
pub const RESAMPLE_SPACING: Real = 0.1;

/// The column names of a track CSV header, in order.
pub const CSV_HEADER: [&str; 4] = ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"];

/// The fewest distinct points a track may be given.
pub const MIN_DISTINCT_POINTS: usize = 4;

/// The smallest radius of curvature a track may have (m): the lane's half-width, and
/// 0.3 m so that the lane field's interpolation error (≤ h² / (4 (R − w))) stays well
/// inside its 0.01 m margin.
pub const MIN_RADIUS: Real = LANE_HALF_WIDTH + 0.3;
/// The least distance between stretches of centre-line that are not neighbours (m): two
/// half-widths, and 0.1 m so the field between two lanes stays exact too.
pub const MIN_SEPARATION: Real = 2.0 * LANE_HALF_WIDTH + 0.1;
/// The largest turn at one point of the resampled centre-line (degrees): a sharper
/// corner's clearance has a kink whose interpolation error (≈ 0.05 m · sin(θ/2)) would
/// exceed the lane field's margin.
pub const MAX_CORNER_DEG: Real = 20.0;

/// The most bytes read from a track file.
pub const MAX_FILE_BYTES: u64 = 64 << 20;
/// The most centre-line points a track file may give.
pub const MAX_INPUT_POINTS: usize = 1_000_000;
/// The longest lap (m): 100 000 centre-line points.
pub const MAX_LENGTH: f64 = 10_000.0;

/// A closed racing track: its centre-line resampled at equal arc length.
///
/// Point `i` is `[x, y, θ]`, at arc length `i · spacing` from point 0 (the start of the
/// lap), with θ the direction from point `i − 1` to point `i` (point 0 from the last
/// point). The track runs from point `len() − 1` back to point 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    points: Vec<[Real; 3]>,
    spacing: Real,
    length: Real,
}

impl Track {
    /// The number of resampled points N.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the track has no points (never, for a track that was built).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The resampled points, `[x, y, θ]`.
    pub fn points(&self) -> &[[Real; 3]] {
        &self.points
    }

    /// Point `i` modulo N, `[x, y, θ]`.
    pub fn point(&self, i: usize) -> [Real; 3] {
        self.points[i % self.points.len()]
    }

    /// The map fitted to the track: its centre-line's bounding box grown by
    /// [`MAP_MARGIN`] on every side (a track file's map; the built-in track keeps the
    /// spec's square).
    pub fn fitted_map(&self) -> crate::bounds::Bounds {
        crate::bounds::Bounds::around(self.points.iter().map(|p| [p[0], p[1]])).grown(MAP_MARGIN)
    }

    /// The arc length between consecutive points, L / N (≈ [`RESAMPLE_SPACING`]).
    pub fn spacing(&self) -> Real {
        self.spacing
    }

    /// The length of the closed centre-line, L, in metres.
    pub fn length(&self) -> Real {
        self.length
    }

    /// Index offset that corresponds to `distance` metres along the track, rounded.
    ///
    /// Not reduced modulo N; a negative or NaN distance gives 0.
    pub fn index_offset(&self, distance: Real) -> usize {
        (distance / self.spacing).round() as usize
    }

    /// Exact Euclidean distance from p to the closed centre-line polyline (all segments).
    pub fn distance_to_centreline(&self, p: [Real; 2]) -> Real {
        let n = self.points.len();
        (0..n)
            .map(|k| self.segment_distance_sq(p, k))
            .fold(Real::INFINITY, Real::min)
            .sqrt()
    }

    /// The distance from p to the centre-line segments near point `around`: those from
    /// point `around − window` to point `around + window` (modulo N). A cheaper stand-in
    /// for [`Track::distance_to_centreline`] when the nearest point is known to be close
    /// to `around` (e.g. from [`Track::nearest_ahead`]); equal to it when the window
    /// covers the whole lap.
    pub fn distance_to_centreline_near(&self, p: [Real; 2], around: usize, window: usize) -> Real {
        let n = self.points.len();
        if 2 * window + 1 >= n {
            return self.distance_to_centreline(p);
        }
        let first = around % n + n - window;
        (first..first + 2 * window)
            .map(|k| self.segment_distance_sq(p, k % n))
            .fold(Real::INFINITY, Real::min)
            .sqrt()
    }

    /// The index of the nearest centre-line point among `from, from+1, …, from+window` (modulo N): the progress search that never moves backwards.
    ///
    /// `from` is taken modulo N and `window` is capped at N − 1; ties go to the point
    /// nearest `from`, and a NaN position gives `from`.
    pub fn nearest_ahead(&self, p: [Real; 2], from: usize, window: usize) -> usize {
        let n = self.points.len();
        let from = from % n;
        let mut best = from;
        let mut best_d = Real::INFINITY;
        for k in 0..=window.min(n - 1) {
            let i = (from + k) % n;
            let q = self.points[i];
            let d = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2);
            if d < best_d {
                best_d = d;
                best = i;
            }
        }
        best
    }

    /// Smallest radius of curvature, from the circumradius of points `stride` indices apart (i−stride, i, i+stride), over the whole lap.
    ///
    /// `stride` is clamped to [1, (N − 1) / 2]; collinear triples count as infinite
    /// radius, so a lap without curvature (impossible for a closed track) gives infinity.
    pub fn min_radius_of_curvature(&self, stride: usize) -> Real {
        self.tightest_turn(stride).0
    }

    /// [`Track::min_radius_of_curvature`] and the index of the point where it is.
    fn tightest_turn(&self, stride: usize) -> (Real, usize) {
        let n = self.points.len();
        let stride = stride.clamp(1, ((n - 1) / 2).max(1));
        let xy = |i: usize| {
            let q = self.points[i % n];
            [f64::from(q[0]), f64::from(q[1])]
        };
        let (mut min, mut at) = (f64::INFINITY, 0);
        for i in 0..n {
            let a = xy(i + n - stride);
            let b = xy(i);
            let c = xy(i + stride);
            let (abx, aby) = (b[0] - a[0], b[1] - a[1]);
            let (acx, acy) = (c[0] - a[0], c[1] - a[1]);
            let cross = abx * acy - aby * acx;
            if cross != 0.0 {
                let ab = abx.hypot(aby);
                let ac = acx.hypot(acy);
                let bc = (c[0] - b[0]).hypot(c[1] - b[1]);
                let radius = ab * bc * ac / (2.0 * cross.abs());
                if radius < min {
                    (min, at) = (radius, i);
                }
            }
        }
        (min as Real, at)
    }

    /// The smallest distance between two centre-line points that are more than `min_arc` metres apart along the track (both ways round): self-avoidance/separation.
    ///
    /// Infinity when no two points are that far apart along the track.
    pub fn min_separation(&self, min_arc: Real) -> Real {
        let n = self.points.len();
        let spacing = f64::from(self.spacing);
        let min_arc = f64::from(min_arc);
        // The largest index distance that is not more than `min_arc` along the track.
        let mut k_max = 0;
        while k_max < n / 2
            && ((k_max + 1) as f64 * spacing)
                .partial_cmp(&min_arc)
                .is_none_or(|o| o.is_le())
        {
            k_max += 1;
        }
        let mut min = Real::INFINITY;
        for i in 0..n {
            let p = self.points[i];
            for j in (i + k_max + 1)..n {
                if n - (j - i) <= k_max {
                    break;
                }
                let q = self.points[j];
                min = min.min((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2));
            }
        }
        min.sqrt()
    }

    /// The squared distance from p to the segment from point `k` to point `k + 1`.
    fn segment_distance_sq(&self, p: [Real; 2], k: usize) -> Real {
        let n = self.points.len();
        let a = self.points[k];
        let b = self.points[(k + 1) % n];
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let (px, py) = (p[0] - a[0], p[1] - a[1]);
        let l2 = dx * dx + dy * dy;
        let t = if l2 > 0.0 {
            ((px * dx + py * dy) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (ex, ey) = (px - t * dx, py - t * dy);
        ex * ex + ey * ey
    }
}

/// A stadium: two 100 m straights 20 m apart joined by hairpins of radius 10 m (the
/// tightest corners of real circuits at scale 1 are of this kind), every 0.5 m, run
/// anticlockwise from the middle of the lower straight; for tests.
#[cfg(test)]
pub(crate) fn stadium() -> Vec<[f64; 2]> {
    let (half, r, step) = (50.0, 10.0, 0.5);
    let mut points = Vec::new();
    let mut x = 0.0;
    while x < half {
        points.push([x, -r]);
        x += step;
    }
    let arc = |centre: f64, from: f64, points: &mut Vec<[f64; 2]>| {
        let n = (std::f64::consts::PI * r / step).round() as usize;
        for k in 0..n {
            let a = from + std::f64::consts::PI * k as f64 / n as f64;
            points.push([centre + r * a.cos(), r * a.sin()]);
        }
    };
    arc(half, -std::f64::consts::FRAC_PI_2, &mut points);
    let mut x = half;
    while x > -half {
        points.push([x, r]);
        x -= step;
    }
    arc(-half, std::f64::consts::FRAC_PI_2, &mut points);
    let mut x = -half;
    while x < 0.0 {
        points.push([x, -r]);
        x += step;
    }
    points
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;
    use std::path::{Path, PathBuf};

    use super::build::build;
    use super::csv::parse_csv;
    use super::*;

    const TAU: Real = std::f64::consts::TAU as Real;

    fn wrap(a: Real) -> Real {
        let pi = PI as Real;
        (a + pi).rem_euclid(2.0 * pi) - pi
    }

    fn dist(a: [Real; 3], b: [Real; 3]) -> Real {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    /// A circle CSV: `n` points of radius `r` about (cx, cy), with widths.
    fn circle_csv(header: &str, r: f64, n: usize, cx: f64, cy: f64) -> String {
        let mut text = format!("{header}\n");
        for k in 0..n {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            text.push_str(&format!(
                "{}, {}, 2.5, 2.5\n",
                cx + r * a.cos(),
                cy + r * a.sin()
            ));
        }
        text
    }

    fn unique_temp_path(tag: &str) -> PathBuf {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        std::env::temp_dir().join(format!(
            "tmppi-track-{tag}-{}-{nanos}.csv",
            std::process::id()
        ))
    }

    #[test]
    fn builtin_is_closed_and_evenly_spaced() {
        let track = Track::builtin();
        let n = track.len();
        assert!(!track.is_empty());
        assert!(
            (300.0..=340.0).contains(&track.length()),
            "{}",
            track.length()
        );
        assert!((track.spacing() - 0.1).abs() < 1e-3, "{}", track.spacing());
        assert!((track.spacing() * n as Real - track.length()).abs() < 1e-3);
        let closing = dist(track.point(n - 1), track.point(0));
        assert!(
            (closing - track.spacing()).abs() < 1e-4,
            "closing gap {closing}"
        );
        for i in 1..n {
            let d = dist(track.point(i - 1), track.point(i));
            assert!((d - track.spacing()).abs() < 1e-4, "step {i}: {d}");
        }
        assert_eq!(track.point(n + 3), track.point(3));
        assert_eq!(track.points().len(), n);
    }

    #[test]
    fn builtin_fits_inside_35() {
        let track = Track::builtin();
        for p in track.points() {
            assert!(p[0].abs() <= 35.0 && p[1].abs() <= 35.0, "{p:?}");
        }
        // Point 0 is the start of the lap, (−24, −24) before centring, heading +y.
        let p0 = track.point(0);
        // (The chord from the last point, on the closing arc, is 0.1 / 16 rad off +y.)
        assert!((wrap(p0[2] - std::f64::consts::FRAC_PI_2 as Real)).abs() < 0.01);
        assert!((p0[0] + 24.0).abs() < 0.5, "{p0:?}");
    }

    #[test]
    fn builtin_curvature_and_separation() {
        let track = Track::builtin();
        let r = track.min_radius_of_curvature(10);
        assert!((7.9..8.1).contains(&r), "min radius {r}");
        let sep = track.min_separation(30.0);
        assert!(sep >= 8.0, "min separation {sep}");
        // The tightest gap is the bottom U-turn over the bottom straight: 9 m.
        assert!((sep - 9.0).abs() < 0.05, "min separation {sep}");
    }

    #[test]
    fn builtin_headings() {
        let track = Track::builtin();
        let n = track.len();
        let max_step = track.spacing() / 8.0 * 1.1;
        let mut total = 0.0;
        let mut cumulative = 0.0;
        let (mut lowest, mut highest): (Real, Real) = (0.0, 0.0);
        let (mut max_rise, mut max_drop): (Real, Real) = (0.0, 0.0);
        for i in 0..n {
            let p = track.point(i);
            let q = track.point(i + n - 1);
            let expected = (p[1] - q[1]).atan2(p[0] - q[0]);
            assert!(wrap(p[2] - expected).abs() < 1e-3, "heading {i}");
            let change = wrap(track.point(i + 1)[2] - p[2]);
            assert!(change.abs() < max_step, "heading change {change} at {i}");
            total += change;
            cumulative += change;
            max_rise = max_rise.max(cumulative - lowest);
            max_drop = max_drop.min(cumulative - highest);
            lowest = lowest.min(cumulative);
            highest = highest.max(cumulative);
        }
        let half_pi = std::f64::consts::FRAC_PI_2 as Real;
        assert!(max_rise > half_pi, "no left turn: {max_rise}");
        assert!(max_drop < -half_pi, "no right turn: {max_drop}");
        assert!((total.abs() - TAU).abs() < 1e-3, "total turning {total}");
    }

    /// Tracks a car cannot drive, and files no track could be, are errors that say what
    /// and where.
    #[test]
    fn undrivable_tracks_are_named_errors() {
        let header = "x_m,y_m,w_tr_right_m,w_tr_left_m";
        let csv = |points: &[[f64; 2]]| {
            let mut text = format!("{header}\n");
            for p in points {
                text.push_str(&format!("{},{},1,1\n", p[0], p[1]));
            }
            text
        };
        let err = |text: &str| {
            Track::from_csv_str(text, 1.0, "t.csv")
                .unwrap_err()
                .to_string()
        };
        // A there-and-back line: it turns on the spot.
        let back = csv(&[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [10.0, 0.1]]);
        assert!(err(&back).contains("turns by 179"), "{}", err(&back));
        // An octagon: 45° corners, each a kink in the lane the field could not follow.
        let octagon: Vec<[f64; 2]> = (0..8)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 8.0;
                [25.0 * a.cos(), 25.0 * a.sin()]
            })
            .collect();
        assert!(err(&csv(&octagon)).contains("turns by 45.0° at one point"));
        // A circle of radius 2 m, tighter than the lane's half-width.
        let small = err(&circle_csv(header, 2.0, 60, 0.0, 0.0));
        assert!(small.contains("turns with a radius of 2.0"), "{small}");
        // A circle of radius 2.8 m is too tight for the lane field's margin; 3 m is fine.
        let tight = err(&circle_csv(header, 2.8, 200, 0.0, 0.0));
        assert!(tight.contains("at least 2.9 m"), "{tight}");
        Track::from_csv_str(&circle_csv(header, 3.0, 200, 0.0, 0.0), 1.0, "t.csv").unwrap();
        // A hairpin whose legs are 1 m apart: its turn is too tight, and its legs …
        let mut hairpin: Vec<[f64; 2]> = (0..=30).map(|i| [i as f64, 0.0]).collect();
        hairpin.extend((0..=30).rev().map(|i| [i as f64, 1.0]));
        assert!(err(&csv(&hairpin)).contains("turns by"));
        // … and a figure eight (a lemniscate, radii ≥ 6.7 m) crosses itself: the lanes
        // join.
        let eight: Vec<[f64; 2]> = (0..400)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 400.0;
                let d = 1.0 + t.sin().powi(2);
                [20.0 * t.cos() / d, 20.0 * t.sin() * t.cos() / d]
            })
            .collect();
        let joined = err(&csv(&eight));
        assert!(
            joined.contains("apart") && joined.contains("lanes join"),
            "{joined}"
        );
        // A megabyte of random numbers: a lap far longer than the map holds.
        let mut rng = tmppi::noise::Stream::new(1);
        let mut random = format!("{header}\n");
        while random.len() < 1 << 20 {
            let (x, y) = (rng.uniform(-30.0, 30.0), rng.uniform(-30.0, 30.0));
            random.push_str(&format!("{x},{y},1,1\n"));
        }
        let long = err(&random);
        assert!(
            long.contains("m long after scaling; the map holds at most"),
            "{long}"
        );
        // A file that never ends (a device) is refused before it is read.
        if Path::new("/dev/zero").exists() {
            let e = Track::from_csv_path(Path::new("/dev/zero"), 1.0).unwrap_err();
            assert!(e.to_string().contains("not a regular file"), "{e}");
        }
    }

    #[test]
    fn circle_csv_loads_centred_and_scaled() {
        let text = circle_csv("# x_m, y_m, w_tr_right_m, w_tr_left_m", 10.0, 50, 3.0, -7.0);
        let track = Track::from_csv_str(&text, 1.0, "circle.csv").unwrap();
        let n = track.len();
        let (mx, my) = track
            .points()
            .iter()
            .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
        assert!((mx / n as Real).abs() < 1e-3 && (my / n as Real).abs() < 1e-3);
        let analytic = TAU * 10.0;
        assert!((track.length() - analytic).abs() < 0.005 * analytic);
        assert!((track.spacing() - 0.1).abs() < 1e-3);
        // Point 0 is the first row (radius 10 on the +x side), heading from the last.
        let p0 = track.point(0);
        assert!((p0[0] - 10.0).abs() < 1e-4 && p0[1].abs() < 1e-4, "{p0:?}");
        let last = track.point(n - 1);
        let expected = (p0[1] - last[1]).atan2(p0[0] - last[0]);
        assert!(wrap(p0[2] - expected).abs() < 1e-4);
        // The last point lies on the polygon edge from vertex 49 to vertex 0.
        let edge = (std::f64::consts::FRAC_PI_2 - std::f64::consts::PI / 50.0) as Real;
        assert!(wrap(p0[2] - edge).abs() < 1e-3, "{}", p0[2]);

        let half = Track::from_csv_str(&text, 0.5, "circle.csv").unwrap();
        assert!((half.length() - 0.5 * track.length()).abs() < 1e-3);
        assert!((half.spacing() - 0.1).abs() < 1e-3);
        assert!((half.point(0)[0] - 5.0).abs() < 1e-4);
    }

    #[test]
    fn rectangle_csv_with_plain_header_and_closing_row() {
        let body = "-10,-5,1,1\n\n10,-5,1,1\r\n10,5,1,1\n-10,5,1,1\n";
        let text = format!("x_m,y_m,w_tr_right_m,w_tr_left_m\n{body}");
        // Its right-angle corners are too sharp to drive: processed, not checked.
        let track = build(&parse_csv(&text, "rect.csv").unwrap(), 1.0, "rect.csv").unwrap();
        assert!((track.length() - 60.0).abs() < 1e-4);
        assert_eq!(track.len(), 600);
        let p0 = track.point(0);
        assert_eq!([p0[0], p0[1]], [-10.0, -5.0]);
        // The last point is on the left edge, below (−10, 5): point 0 heads −y.
        assert!(wrap(p0[2] + std::f64::consts::FRAC_PI_2 as Real).abs() < 1e-5);
        // Point 100 is 10 m along the bottom edge, heading +x.
        let p = track.point(100);
        assert!(p[0].abs() < 1e-4 && (p[1] + 5.0).abs() < 1e-4 && p[2].abs() < 1e-5);
        // At a right-angle corner, the circumradius of points `stride` apart is half the
        // hypotenuse: √2 · stride · spacing / 2.
        let r10 = track.min_radius_of_curvature(10);
        assert!((r10 - Real::sqrt(2.0) / 2.0).abs() < 1e-3, "{r10}");
        let r1 = track.min_radius_of_curvature(1);
        assert!((r1 - Real::sqrt(2.0) / 20.0).abs() < 1e-4, "{r1}");
        // More than 25 m apart along the track, the closest points face each other across
        // the 10 m gap; more than 12 m apart, they cut a corner: 12.1 / √2.
        assert!((track.min_separation(25.05) - 10.0).abs() < 1e-3);
        let cut = track.min_separation(12.05);
        assert!((cut - 12.1 / Real::sqrt(2.0)).abs() < 1e-3, "{cut}");
        // No two points are more than 30 m apart both ways round a 60 m lap.
        assert_eq!(track.min_separation(30.05), Real::INFINITY);
        // A closing row equal to the first is dropped.
        let closed = format!("{text}-10,-5,1,1\n");
        let parsed = parse_csv(&closed, "rect.csv").unwrap();
        assert_eq!(build(&parsed, 1.0, "rect.csv").unwrap(), track);
        let err = Track::from_csv_str(&text, 1.0, "rect.csv").unwrap_err();
        assert!(err.to_string().contains("turns by 90.0°"), "{err}");
    }

    #[test]
    fn csv_from_path() {
        let path = unique_temp_path("load");
        let text = circle_csv("#x_m,y_m,w_tr_right_m,w_tr_left_m", 12.0, 80, 0.0, 0.0);
        std::fs::write(&path, &text).unwrap();
        let loaded = Track::from_csv_path(&path, 1.0);
        std::fs::remove_file(&path).unwrap();
        let track = loaded.unwrap();
        assert_eq!(track, Track::from_csv_str(&text, 1.0, "x").unwrap());
        assert!((track.length() - TAU * 12.0).abs() < 0.005 * TAU * 12.0);
    }

    #[test]
    fn error_missing_file_names_the_path() {
        let path = unique_temp_path("missing");
        let err = Track::from_csv_path(&path, 1.0).unwrap_err();
        assert!(matches!(err, TrackError::Io { .. }), "{err:?}");
        assert!(
            err.to_string().contains(&path.display().to_string()),
            "{err}"
        );
    }

    #[test]
    fn error_bad_header_shows_what_was_found() {
        let text = "x,y,right,left\n1,2,3,4\n";
        let err = Track::from_csv_str(text, 1.0, "bad.csv").unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, TrackError::BadHeader { line: 1, .. }),
            "{err:?}"
        );
        assert!(msg.contains("x,y,right,left") && msg.contains("x_m,y_m,w_tr_right_m,w_tr_left_m"));
        assert!(msg.contains("bad.csv"), "{msg}");
        let err = Track::from_csv_str("\n\n", 1.0, "empty.csv").unwrap_err();
        assert!(matches!(err, TrackError::BadHeader { .. }), "{err:?}");
        // Three of the four names is still a bad header.
        let err = Track::from_csv_str("# x_m, y_m, w_tr_right_m\n", 1.0, "f").unwrap_err();
        assert!(matches!(err, TrackError::BadHeader { .. }), "{err:?}");
    }

    #[test]
    fn negative_widths_are_refused_with_their_line() {
        let text = circle_csv("x_m,y_m,w_tr_right_m,w_tr_left_m", 12.0, 80, 0.0, 0.0);
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        let cells: Vec<&str> = lines[3].split(',').collect();
        lines[3] = format!("{},{},{},-1.5", cells[0], cells[1], cells[2]);
        let err = Track::from_csv_str(&lines.join("\n"), 1.0, "t.csv").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("t.csv:4") && msg.contains("w_tr_left_m") && msg.contains("negative"),
            "{msg}"
        );
    }

    #[test]
    fn error_bad_cells_name_line_column_and_text() {
        let header = "# x_m,y_m,w_tr_right_m,w_tr_left_m\n";
        let text = format!("{header}0,0,1,1\n1,0,1,1\n\n1,1,1,abc\n");
        let err = Track::from_csv_str(&text, 1.0, "cells.csv").unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, TrackError::BadCell { line: 5, .. }),
            "{err:?}"
        );
        assert!(
            msg.contains("cells.csv:5") && msg.contains("abc") && msg.contains("w_tr_left_m"),
            "{msg}"
        );

        let text = format!("{header}0,0,1,1\n1,inf,1,1\n");
        let err = Track::from_csv_str(&text, 1.0, "cells.csv").unwrap_err();
        assert!(
            matches!(err, TrackError::BadCell { line: 3, .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains("inf"));

        let text = format!("{header}0,0,1,1\n1,0,1\n");
        let err = Track::from_csv_str(&text, 1.0, "cells.csv").unwrap_err();
        assert!(
            matches!(
                err,
                TrackError::WrongCellCount {
                    line: 3,
                    found: 3,
                    ..
                }
            ),
            "{err:?}"
        );
        assert!(err.to_string().contains("cells.csv:3"));
    }

    #[test]
    fn error_too_few_points() {
        let header = "x_m,y_m,w_tr_right_m,w_tr_left_m\n";
        // Three distinct corners plus a closing duplicate and a repeat.
        let text = format!("{header}0,0,1,1\n10,0,1,1\n10,0,1,1\n0,10,1,1\n0,0,1,1\n");
        let err = Track::from_csv_str(&text, 1.0, "few.csv").unwrap_err();
        assert!(
            matches!(err, TrackError::TooFewPoints { found: 3, .. }),
            "{err:?}"
        );
        let err = Track::from_polyline(&[], 1.0).unwrap_err();
        assert!(
            matches!(err, TrackError::TooFewPoints { found: 0, .. }),
            "{err:?}"
        );
        // Four distinct points are enough to process (the square's sharp corners are
        // then refused as undrivable, see `undrivable_tracks_are_named_errors`).
        let square = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        assert!(build(&square, 1.0, "square").is_ok());
    }

    #[test]
    fn the_fitted_scale_is_the_smallest_two_digit_one_at_which_the_hairpins_fit() {
        let points = stadium();
        // Radius 10 m: the lane needs 2.9 m, so 0.29 (0.2895 rounded up).
        let scale = super::build::fitted_scale(&points, "stadium").unwrap();
        assert_eq!(scale, 0.29);
        let track = Track::from_polyline(&points, scale).unwrap();
        let stride = (LANE_HALF_WIDTH / track.spacing()).round() as usize;
        assert!(track.min_radius_of_curvature(stride) >= MIN_RADIUS * 0.999);
        // One step lower on the two-digit grid the hairpins are too tight.
        let err = Track::from_polyline(&points, 0.28).unwrap_err();
        assert!(matches!(err, TrackError::TooTight { .. }), "{err:?}");
        // The rule from above: a stadium 100 times larger (its fitted map at scale 1
        // more cells than a field holds) comes out 100 times smaller.
        let huge: Vec<[f64; 2]> = points
            .iter()
            .map(|p| [p[0] * 100.0, p[1] * 100.0])
            .collect();
        assert!(matches!(
            Track::from_polyline(&huge, 1.0),
            Err(TrackError::TooLarge { .. })
        ));
        assert_eq!(super::build::fitted_scale(&huge, "huge").unwrap(), 0.0029);
        // The CSV entry point gives the same.
        let mut csv = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
        for p in &points {
            csv.push_str(&format!("{},{},3,3\n", p[0], p[1]));
        }
        assert_eq!(Track::fitted_scale(&csv, "stadium.csv").unwrap(), 0.29);
    }

    #[test]
    fn a_track_that_crosses_itself_has_no_scale_and_says_where() {
        // A figure of eight (a lemniscate): its two stretches cross at the middle, as
        // Suzuka's do under the bridge, at every scale.
        let points: Vec<[f64; 2]> = (0..800)
            .map(|i| {
                let t = i as f64 / 800.0 * std::f64::consts::TAU;
                let d = 1.0 + t.sin().powi(2);
                [100.0 * t.cos() / d, 100.0 * t.sin() * t.cos() / d]
            })
            .collect();
        let err = super::build::fitted_scale(&points, "eight").unwrap_err();
        assert!(matches!(err, TrackError::LanesTouch { .. }), "{err:?}");
        assert!(err.to_string().contains("eight"), "{err}");
    }

    #[test]
    fn the_fitted_map_is_the_bounding_box_and_the_margin() {
        let track = Track::from_polyline(&stadium(), 1.0).unwrap();
        let map = track.fitted_map();
        // The stadium spans 120 × 20 m about its mean (x is symmetric, y nearly so).
        let [w, h] = map.size();
        assert!((w - (120.0 + 2.0 * MAP_MARGIN)).abs() < 0.01, "{w}");
        assert!((h - (20.0 + 2.0 * MAP_MARGIN)).abs() < 0.01, "{h}");
        for p in track.points() {
            assert!(p[0] - map.lo[0] >= MAP_MARGIN - 1e-3 && map.hi[0] - p[0] >= MAP_MARGIN - 1e-3);
            assert!(p[1] - map.lo[1] >= MAP_MARGIN - 1e-3 && map.hi[1] - p[1] >= MAP_MARGIN - 1e-3);
        }
    }

    #[test]
    fn error_too_large_suggests_a_scale_that_fits() {
        // A 2 km circle: its fitted map (2.02 km square) is more cells than a lane field
        // holds.
        let text = circle_csv("x_m,y_m,w_tr_right_m,w_tr_left_m", 1000.0, 600, 100.0, 0.0);
        let err = Track::from_csv_str(&text, 1.0, "big.csv").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("scale") && msg.contains("big.csv") && msg.contains("2020 × 2020 m"),
            "{msg}"
        );
        let TrackError::TooLarge {
            suggested_scale, ..
        } = err
        else {
            panic!("{err:?}");
        };
        assert!(
            suggested_scale > 0.4 && suggested_scale < 0.6,
            "{suggested_scale}"
        );
        assert!(msg.contains(&suggested_scale.to_string()), "{msg}");
        let fitted = Track::from_csv_str(&text, suggested_scale, "big.csv").unwrap();
        let cells = crate::field::ClearanceField::cells_of(&fitted.fitted_map().grown(0.1));
        assert!(cells[0] * cells[1] <= crate::field::MAX_CELLS, "{cells:?}");
    }

    #[test]
    fn error_invalid_scale() {
        let text = circle_csv("x_m,y_m,w_tr_right_m,w_tr_left_m", 10.0, 50, 0.0, 0.0);
        for scale in [0.0, Real::NAN, -1.0, Real::INFINITY] {
            let err = Track::from_csv_str(&text, scale, "s.csv").unwrap_err();
            assert!(
                matches!(err, TrackError::InvalidScale { .. }),
                "{scale}: {err:?}"
            );
            assert!(err.to_string().contains("scale"));
            let err =
                Track::from_polyline(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], scale)
                    .unwrap_err();
            assert!(
                matches!(err, TrackError::InvalidScale { .. }),
                "{scale}: {err:?}"
            );
        }
        let err = Track::from_polyline(&[[0.0, 0.0], [f64::NAN, 0.0]], 1.0).unwrap_err();
        assert!(
            matches!(err, TrackError::NonFinitePoint { index: 1, .. }),
            "{err:?}"
        );
    }

    #[test]
    fn distance_to_centreline_on_and_off_the_line() {
        let track = Track::builtin();
        for i in [0, 17, 555, track.len() - 1] {
            let p = track.point(i);
            assert!(track.distance_to_centreline([p[0], p[1]]) < 1e-5);
        }
        // Midpoints of segments, the closing one (last point to point 0) included, lie on
        // the centre-line too.
        let n = track.len();
        for i in [0, 1000, n - 1] {
            let (a, b) = (track.point(i), track.point(i + 1));
            let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
            assert!(track.distance_to_centreline(mid) < 1e-4, "segment {i}");
        }
        // 24 m up the first straight (x = −24 before centring), heading +y.
        let i = track.index_offset(24.0);
        assert_eq!(i, (24.0 / track.spacing()).round() as usize);
        let p = track.point(i);
        assert!(wrap(p[2] - std::f64::consts::FRAC_PI_2 as Real).abs() < 1e-3);
        let normal = [-p[2].sin(), p[2].cos()];
        for side in [1.0, -1.0] {
            let q = [p[0] + side * 2.6 * normal[0], p[1] + side * 2.6 * normal[1]];
            let d = track.distance_to_centreline(q);
            assert!((d - 2.6).abs() < 1e-3, "{d}");
            let near = track.distance_to_centreline_near(q, i, 50);
            assert!((near - d).abs() < 1e-6, "{near} vs {d}");
        }
        // A point between two straights 16 m apart is 8 m from both.
        let q = [p[0] + 8.0, p[1]];
        assert!((track.distance_to_centreline(q) - 8.0).abs() < 1e-2);
    }

    #[test]
    fn nearest_ahead_never_goes_back() {
        let track = Track::builtin();
        let n = track.len();
        let at = |i: usize| {
            let p = track.point(i);
            [p[0], p[1]]
        };
        assert_eq!(track.nearest_ahead(at(100), 90, 30), 100);
        assert_eq!(track.nearest_ahead(at(100), 90 + n, 30), 100);
        // Wrap-around: from near the end of the lap to just past the start.
        assert_eq!(track.nearest_ahead(at(3), n - 5, 20), 3);
        // A point behind `from` gives `from` (the nearest allowed), never an index behind.
        assert_eq!(track.nearest_ahead(at(n - 20), n - 5, 20), n - 5);
        assert_eq!(track.nearest_ahead(at(50), 60, 30), 60);
        // Past the window, the farthest allowed point.
        assert_eq!(track.nearest_ahead(at(200), 100, 30), 130);
        for from in [0, 7, n - 3, n - 1] {
            for target in [0, 5, n / 2, n - 2] {
                let i = track.nearest_ahead(at(target), from, 40);
                assert!((i + n - from) % n <= 40, "from {from} to {target}: {i}");
            }
        }
        // A window as long as the lap finds the true nearest point.
        assert_eq!(track.nearest_ahead(at(1234), 1300, 10 * n), 1234);
    }
}
