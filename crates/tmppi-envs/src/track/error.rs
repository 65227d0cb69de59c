//! Why a track could not be loaded or built: one variant per way a file or a
//! polyline can fail, each saying what and where.

use std::path::PathBuf;

use super::{CSV_HEADER, LANE_HALF_WIDTH, MAX_CORNER_DEG, MIN_RADIUS, MIN_SEPARATION};
use crate::Real;
use crate::field::MAX_CELLS;

/// Why a track could not be loaded or built.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// The track file is missing or could not be read.
    #[error("cannot read the track file `{}`: {error}", .path.display())]
    Io {
        /// The file that was asked for.
        path: PathBuf,
        /// What the operating system said.
        error: std::io::Error,
    },
    /// The first non-empty line is not the expected header.
    #[error(
        "{file}:{line}: bad header `{found}`; expected `{expected}` \
         (a leading `#` and spaces around the names are allowed)"
    )]
    BadHeader {
        /// The file (or other source) being read.
        file: String,
        /// The 1-based line number of the header.
        line: usize,
        /// The header line as found.
        found: String,
        /// The header that is expected.
        expected: String,
    },
    /// A data row does not have the expected number of cells.
    #[error("{file}:{line}: expected {expected} comma-separated cells ({}), found {found}", CSV_HEADER.join(","))]
    WrongCellCount {
        /// The file (or other source) being read.
        file: String,
        /// The 1-based line number of the row.
        line: usize,
        /// How many cells the row has.
        found: usize,
        /// How many cells a row must have.
        expected: usize,
    },
    /// A cell is not a number, or not a finite one.
    #[error("{file}:{line}: column `{column}`: `{text}` is not a finite number")]
    BadCell {
        /// The file (or other source) being read.
        file: String,
        /// The 1-based line number of the row.
        line: usize,
        /// The name of the cell's column.
        column: String,
        /// The cell's text.
        text: String,
    },
    /// A width cell is negative.
    #[error(
        "{file}:{line}: column `{column}`: the width {value} m is negative; widths are at least 0"
    )]
    NegativeWidth {
        /// The file (or other source) being read.
        file: String,
        /// The 1-based line number of the row.
        line: usize,
        /// The name of the cell's column.
        column: String,
        /// The width.
        value: f64,
    },
    /// A point of a given polyline is not finite.
    #[error("{file}: point {index} is not finite: ({x}, {y})")]
    NonFinitePoint {
        /// The source of the polyline.
        file: String,
        /// The 0-based index of the point.
        index: usize,
        /// Its x coordinate.
        x: f64,
        /// Its y coordinate.
        y: f64,
    },
    /// The track has too few distinct points to make a closed loop.
    #[error("{file}: the track has {found} distinct points; at least {min} are needed")]
    TooFewPoints {
        /// The source of the track.
        file: String,
        /// How many distinct points it has.
        found: usize,
        /// How many it needs.
        min: usize,
    },
    /// The track is too short to resample into a handful of points.
    #[error("{file}: the track is only {length} m long after scaling; it must be at least {min} m")]
    TooShort {
        /// The source of the track.
        file: String,
        /// Its length after scaling, in metres.
        length: f64,
        /// The shortest length accepted, in metres.
        min: f64,
    },
    /// After centring and scaling, the map fitted to the track is larger than a lane
    /// field can cover.
    #[error(
        "{file}: the track is too large: scaled by {scale}, the map fitted to it is \
         {width:.0} × {height:.0} m, more than the {} million cells of 0.1 m a lane field \
         holds; try `scale = {suggested_scale}`",
        MAX_CELLS >> 20
    )]
    TooLarge {
        /// The source of the track.
        file: String,
        /// The scale that was used.
        scale: Real,
        /// The fitted map's width (m).
        width: f64,
        /// The fitted map's height (m).
        height: f64,
        /// A scale with which the track fits.
        suggested_scale: Real,
    },
    /// The track file is larger than any track this map can hold.
    #[error("the track file `{}` is larger than {limit} bytes; a track CSV for this map is far smaller", .path.display())]
    FileTooLarge {
        /// The file.
        path: PathBuf,
        /// The most bytes read.
        limit: u64,
    },
    /// The track has more points or length than the map can hold.
    #[error("{file}: {what}")]
    TooMuch {
        /// The source of the track.
        file: String,
        /// What is too large, with the numbers.
        what: String,
    },
    /// The centre-line turns more tightly than the lane allows.
    #[error(
        "{file}: the centre-line turns with a radius of {radius:.2} m at {at_m:.1} m along the \
         track ({x:.2}, {y:.2}); it must be at least {:.1} m (the lane's half-width and {:.1} \
         m, so the planner's lane test stays within its margin)",
        MIN_RADIUS,
        MIN_RADIUS - LANE_HALF_WIDTH
    )]
    TooTight {
        /// The source of the track.
        file: String,
        /// The radius of curvature there (m).
        radius: Real,
        /// Where, as arc length from the start (m).
        at_m: Real,
        /// The point's x (m).
        x: Real,
        /// The point's y (m).
        y: Real,
    },
    /// Two stretches of the centre-line that are not neighbours along the track come
    /// closer than two lane half-widths, so their lanes touch.
    #[error(
        "{file}: the centre-line at {a_m:.1} m ({ax:.2}, {ay:.2}) and at {b_m:.1} m ({bx:.2}, \
         {by:.2}) along the track are {distance:.2} m apart; stretches that are not \
         neighbours must stay at least {:.1} m apart (two lane half-widths and {:.1} m), or \
         the lanes join",
        MIN_SEPARATION,
        MIN_SEPARATION - 2.0 * LANE_HALF_WIDTH
    )]
    LanesTouch {
        /// The source of the track.
        file: String,
        /// Their distance (m).
        distance: Real,
        /// Arc length of the first point (m).
        a_m: Real,
        /// The first point's x.
        ax: Real,
        /// The first point's y.
        ay: Real,
        /// Arc length of the second point (m).
        b_m: Real,
        /// The second point's x.
        bx: Real,
        /// The second point's y.
        by: Real,
    },
    /// The centre-line has a corner: it turns by more than [`MAX_CORNER_DEG`] at one
    /// point.
    #[error(
        "{file}: the centre-line turns by {degrees:.1}° at one point, {at_m:.1} m along the \
         track ({x:.2}, {y:.2}); at most {}° (round the corner with more points)",
        MAX_CORNER_DEG
    )]
    Corner {
        /// The source of the track.
        file: String,
        /// The turn there (degrees).
        degrees: Real,
        /// Where, as arc length from the start (m).
        at_m: Real,
        /// The point's x (m).
        x: Real,
        /// The point's y (m).
        y: Real,
    },
    /// The scale is not finite and positive.
    #[error("{file}: invalid scale {scale}: it must be finite and > 0")]
    InvalidScale {
        /// The source of the track.
        file: String,
        /// The scale that was given.
        scale: Real,
    },
}
