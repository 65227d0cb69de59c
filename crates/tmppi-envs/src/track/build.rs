//! Building a track from a closed polyline: checked, centred, scaled, resampled at equal
//! arc length with its headings, then checked to be a lane a car can follow.

use super::{
    LANE_HALF_WIDTH, MAP_MARGIN, MAX_CORNER_DEG, MAX_LENGTH, MIN_DISTINCT_POINTS, MIN_RADIUS,
    MIN_SEPARATION, RESAMPLE_SPACING, Track, TrackError,
};
use crate::Real;
use crate::bounds::Bounds;
use crate::field::{CELL, ClearanceField, MAX_CELLS};

/// The fewest points a resampled track may have.
const MIN_RESAMPLED_POINTS: usize = 4;

impl Track {
    /// Builds a track from a closed centre-line polyline: drops a last point equal to the
    /// first, centres the points on their mean, multiplies them by `scale` (which must be
    /// finite and positive), checks that a lane field can cover the map fitted to it
    /// ([`Track::fitted_map`]), resamples at equal arc
    /// length (point 0 is the first given point), computes the headings, and checks
    /// that the car can follow it: every radius of curvature at least the lane's
    /// half-width, stretches that are not neighbours at least two half-widths apart.
    pub fn from_polyline(points: &[[f64; 2]], scale: Real) -> Result<Track, TrackError> {
        checked(points, scale, "the given polyline")
    }
}

/// Checks that a scale is finite and positive.
pub(super) fn check_scale(scale: Real, file: &str) -> Result<(), TrackError> {
    if scale.is_finite() && scale > 0.0 {
        Ok(())
    } else {
        Err(TrackError::InvalidScale {
            file: file.to_owned(),
            scale,
        })
    }
}

/// The number of distinct points (−0 and +0 count as equal).
fn count_distinct(points: &[[f64; 2]]) -> usize {
    let mut keys: Vec<[u64; 2]> = points
        .iter()
        .map(|p| [(p[0] + 0.0).to_bits(), (p[1] + 0.0).to_bits()])
        .collect();
    keys.sort_unstable();
    keys.dedup();
    keys.len()
}

/// `x` rounded down to two significant digits (for suggesting a scale).
fn floor_two_digits(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return x;
    }
    let unit = 10_f64.powf(x.log10().floor() - 1.0);
    (x / unit).floor() * unit
}

/// The processing every track goes through: drop a closing duplicate, centre, scale,
/// check the fit, resample at equal arc length and compute headings.
pub(super) fn build(input: &[[f64; 2]], scale: Real, file: &str) -> Result<Track, TrackError> {
    let points = centred_and_scaled(input, scale, file)?;
    let (resampled, spacing, total) = resampled(&points, file)?;
    let n = resampled.len();
    let track_points = (0..n)
        .map(|i| {
            let p = resampled[i];
            let q = resampled[(i + n - 1) % n];
            let theta = (p[1] - q[1]).atan2(p[0] - q[0]);
            [p[0] as Real, p[1] as Real, theta as Real]
        })
        .collect();
    Ok(Track {
        points: track_points,
        spacing: spacing as Real,
        length: total as Real,
    })
}

/// The first steps of [`build`]: the input checked (a finite scale, finite points, at
/// least [`MIN_DISTINCT_POINTS`] of them once a closing duplicate is dropped), centred
/// on its mean and scaled, and checked to fit the map with the lane.
fn centred_and_scaled(
    input: &[[f64; 2]],
    scale: Real,
    file: &str,
) -> Result<Vec<[f64; 2]>, TrackError> {
    check_scale(scale, file)?;
    if let Some((index, p)) = input
        .iter()
        .enumerate()
        .find(|(_, p)| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(TrackError::NonFinitePoint {
            file: file.to_owned(),
            index,
            x: p[0],
            y: p[1],
        });
    }
    let mut points = input.to_vec();
    if points.len() >= 2 && points.first() == points.last() {
        points.pop();
    }
    let distinct = count_distinct(&points);
    if distinct < MIN_DISTINCT_POINTS {
        return Err(TrackError::TooFewPoints {
            file: file.to_owned(),
            found: distinct,
            min: MIN_DISTINCT_POINTS,
        });
    }

    // Centre on the mean, then scale.
    let m = points.len();
    let (sx, sy) = points
        .iter()
        .fold((0.0, 0.0), |(sx, sy), p| (sx + p[0], sy + p[1]));
    let (mx, my) = (sx / m as f64, sy / m as f64);
    let s = f64::from(scale);
    for p in &mut points {
        *p = [(p[0] - mx) * s, (p[1] - my) * s];
    }

    // The polyline's extent is its vertices' extent (the resampled points lie on it).
    // The lane field over the fitted map and a cell beyond, counted as the field counts
    // its cells, must have at most MAX_CELLS.
    let field = Bounds::around(points.iter().map(|p| [p[0] as Real, p[1] as Real]))
        .grown(MAP_MARGIN)
        .grown(CELL);
    let [cx, cy] = ClearanceField::cells_of(&field);
    if cx * cy > MAX_CELLS {
        let [width, height] = field.size().map(f64::from);
        // The margin does not scale: the suggestion shrinks the extent without it.
        let margin = 2.0 * f64::from(MAP_MARGIN + CELL);
        let room = (MAX_CELLS as f64).sqrt() * f64::from(CELL) - margin;
        let shrink = room / (width - margin).max(height - margin);
        return Err(TrackError::TooLarge {
            file: file.to_owned(),
            scale,
            width,
            height,
            suggested_scale: floor_two_digits(s * shrink) as Real,
        });
    }
    Ok(points)
}

/// The closed polyline `points` resampled at equal arc length, with its spacing and its
/// length, after checking the length against [`MAX_LENGTH`] and the number of points
/// against [`MIN_RESAMPLED_POINTS`].
fn resampled(points: &[[f64; 2]], file: &str) -> Result<(Vec<[f64; 2]>, f64, f64), TrackError> {
    // Cumulative arc length along the closed polyline.
    let m = points.len();
    let mut cum = Vec::with_capacity(m + 1);
    cum.push(0.0);
    for k in 0..m {
        let (a, b) = (points[k], points[(k + 1) % m]);
        cum.push(cum[k] + (b[0] - a[0]).hypot(b[1] - a[1]));
    }
    let total = cum[m];
    if total > MAX_LENGTH {
        return Err(TrackError::TooMuch {
            file: file.to_owned(),
            what: format!(
                "the lap is {total:.0} m long after scaling; the map holds at most {MAX_LENGTH} m"
            ),
        });
    }
    let n = (total / f64::from(RESAMPLE_SPACING)).round() as usize;
    if n < MIN_RESAMPLED_POINTS {
        return Err(TrackError::TooShort {
            file: file.to_owned(),
            length: total,
            min: (MIN_RESAMPLED_POINTS as f64 - 0.5) * f64::from(RESAMPLE_SPACING),
        });
    }
    let spacing = total / n as f64;

    let mut resampled = Vec::with_capacity(n);
    let mut seg = 0;
    for i in 0..n {
        let at = i as f64 * spacing;
        while seg + 1 < m && cum[seg + 1] < at {
            seg += 1;
        }
        let (a, b) = (points[seg], points[(seg + 1) % m]);
        let len = cum[seg + 1] - cum[seg];
        let t = if len > 0.0 {
            ((at - cum[seg]) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        resampled.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
    }
    Ok((resampled, spacing, total))
}

/// [`build`], then the checks that the car can follow the track ([`check_drivable`]).
pub(super) fn checked(points: &[[f64; 2]], scale: Real, file: &str) -> Result<Track, TrackError> {
    let track = build(points, scale, file)?;
    check_drivable(&track, file)?;
    Ok(track)
}

/// Checks that the lane is a lane a car can follow and the planner can test exactly:
/// no corner sharper than [`MAX_CORNER_DEG`] at one point; every radius of curvature at
/// the lane's scale (the circumradius of points a half-width apart along the track) at
/// least [`MIN_RADIUS`]; and centre-line points more than π w apart along the track
/// (both ways round) at least [`MIN_SEPARATION`] apart, so the lanes of different
/// stretches never join (a U-turn of radius R brings its legs 2R apart, πR along the
/// track). The last two allow 0.1% for rounding.
fn check_drivable(track: &Track, file: &str) -> Result<(), TrackError> {
    let w = LANE_HALF_WIDTH;
    let arc = |i: usize| i as Real * track.spacing;
    let n = track.len();
    if let Some((i, turn)) = (0..n)
        .map(|i| {
            let turn = track.point(i + 1)[2] - track.point(i)[2];
            (i, crate::wrap_angle(turn).abs().to_degrees())
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        && turn > MAX_CORNER_DEG
    {
        let p = track.point(i);
        return Err(TrackError::Corner {
            file: file.to_owned(),
            degrees: turn,
            at_m: arc(i),
            x: p[0],
            y: p[1],
        });
    }
    let stride = (w / track.spacing).round() as usize;
    let (radius, i) = track.tightest_turn(stride);
    if radius < MIN_RADIUS * 0.999 {
        let p = track.point(i);
        return Err(TrackError::TooTight {
            file: file.to_owned(),
            radius,
            at_m: arc(i),
            x: p[0],
            y: p[1],
        });
    }
    if let Some((distance, i, j)) =
        closest_non_neighbours(track, std::f32::consts::PI * w, MIN_SEPARATION)
        && distance < MIN_SEPARATION * 0.999
    {
        let (a, b) = (track.point(i), track.point(j));
        return Err(TrackError::LanesTouch {
            file: file.to_owned(),
            distance,
            a_m: arc(i),
            ax: a[0],
            ay: a[1],
            b_m: arc(j),
            bx: b[0],
            by: b[1],
        });
    }
    Ok(())
}

/// The closest pair of centre-line points (distance, i, j) more than `min_arc` apart
/// along the track both ways round, among the pairs closer than `within`; points are
/// bucketed in cells of side `within`, so only neighbouring cells are compared.
fn closest_non_neighbours(
    track: &Track,
    min_arc: Real,
    within: Real,
) -> Option<(Real, usize, usize)> {
    let n = track.len();
    let min_steps = (min_arc / track.spacing).ceil() as usize;
    let cell = |p: [Real; 3]| {
        (
            (p[0] / within).floor() as i32,
            (p[1] / within).floor() as i32,
        )
    };
    let mut cells: std::collections::HashMap<(i32, i32), Vec<usize>> = Default::default();
    for (i, &p) in track.points().iter().enumerate() {
        cells.entry(cell(p)).or_default().push(i);
    }
    let mut best: Option<(Real, usize, usize)> = None;
    for (i, &p) in track.points().iter().enumerate() {
        let (cx, cy) = cell(p);
        for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))) {
            for &j in cells.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                let steps = j.abs_diff(i);
                if j <= i || steps.min(n - steps) <= min_steps {
                    continue;
                }
                let q = track.points()[j];
                let d = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
                if d < within && best.is_none_or(|b| d < b.0) {
                    best = Some((d, i, j));
                }
            }
        }
    }
    best
}

/// The smallest scale, rounded up to two significant digits, at which the closed
/// polyline `input` is a track a car can follow ([`checked`]): its tightest corner has
/// radius [`MIN_RADIUS`], its stretches [`MIN_SEPARATION`] between them (see
/// [`Track::fitted_scale`]).
pub(super) fn fitted_scale(input: &[[f64; 2]], file: &str) -> Result<Real, TrackError> {
    let fits = |s: f64| checked(input, s as Real, file).map(|_| ());
    // What a larger scale cures (a corner at one point is the same at any scale).
    let too_small = |e: &TrackError| {
        matches!(
            e,
            TrackError::TooTight { .. }
                | TrackError::LanesTouch { .. }
                | TrackError::TooShort { .. }
        )
    };
    // A bracket: `lo` fails for being too small, `hi` fits. From 1, halved while the
    // fitted map is too large.
    let mut hi = 1.0;
    let first = loop {
        match fits(hi) {
            Err(TrackError::TooLarge { .. }) if hi > 1e-9 => hi /= 2.0,
            other => break other,
        }
    };
    let mut lo = hi;
    match first {
        Ok(()) => {
            while lo > 1e-9 && fits(lo).is_ok() {
                lo /= 2.0;
            }
        }
        Err(e) if too_small(&e) => loop {
            hi *= 2.0;
            match fits(hi) {
                Ok(()) => break,
                Err(e) if too_small(&e) => lo = hi,
                // Too large before it is loose enough: no scale fits; the tight corner
                // is what to fix.
                Err(TrackError::TooLarge { .. }) => return Err(e),
                Err(e) => return Err(e),
            }
        },
        Err(e) => return Err(e),
    }
    // Bisection on the logarithm, to 0.1%.
    while hi / lo > 1.001 {
        let mid = (lo * hi).sqrt();
        if fits(mid).is_ok() {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    // Rounded up to two significant digits, a step further while it fails (the checks
    // need not be monotone in the scale).
    let unit = 10_f64.powf(hi.log10().floor() - 1.0);
    let mut scale = (hi / unit).ceil() * unit;
    loop {
        match fits(scale) {
            Ok(()) => return Ok(scale as Real),
            Err(e) if too_small(&e) => scale += unit,
            Err(e) => return Err(e),
        }
    }
}
