//! Reading a track CSV (the racetrack-database convention): the header and the rows
//! checked line by line, the points then built as any polyline is.

use std::path::Path;

use super::build::{check_scale, checked, fitted_scale};
use super::{CSV_HEADER, MAX_FILE_BYTES, MAX_INPUT_POINTS, Track, TrackError};
use crate::Real;

impl Track {
    /// Loads a track from a CSV file (see [`Track::from_csv_str`] for the format), of
    /// at most [`MAX_FILE_BYTES`].
    pub fn from_csv_path(path: &Path, scale: Real) -> Result<Track, TrackError> {
        let text = read_csv_file(path)?;
        Track::from_csv_str(&text, scale, &path.display().to_string())
    }

    /// Parses a track CSV: a header `x_m,y_m,w_tr_right_m,w_tr_left_m` (an optional
    /// leading `#` and spaces around the names are allowed), then one row per
    /// centre-line point with 4 finite numbers; empty lines are skipped and the widths
    /// are ignored. The points are then processed as by [`Track::from_polyline`].
    /// `source` names the text in error messages.
    pub fn from_csv_str(text: &str, scale: Real, source: &str) -> Result<Track, TrackError> {
        check_scale(scale, source)?;
        checked(&parse_csv(text, source)?, scale, source)
    }

    /// The scale a track CSV is raced at unless one is given: the smallest, rounded up
    /// to two significant digits, at which the track passes every check of
    /// [`Track::from_csv_str`]: no corner tighter than [`super::MIN_RADIUS`] (the lane's
    /// half-width and 0.3 m), no two stretches closer than [`super::MIN_SEPARATION`].
    /// Real circuits, whose hairpins are the tightest places, come out at 0.1–0.5
    /// (laps of 0.3–2.5 km). Found by bisection on the scale's logarithm, to 0.1%.
    pub fn fitted_scale(text: &str, source: &str) -> Result<Real, TrackError> {
        fitted_scale(&parse_csv(text, source)?, source)
    }
}

/// The text of the track CSV at `path`: a regular file of at most [`MAX_FILE_BYTES`],
/// UTF-8.
pub(crate) fn read_csv_file(path: &Path) -> Result<String, TrackError> {
    use std::io::Read;
    let io = |error| TrackError::Io {
        path: path.to_path_buf(),
        error,
    };
    // Only a regular file: a FIFO would block the open, a device never end.
    let regular = std::fs::metadata(path).map_err(io)?;
    if !regular.is_file() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file (a device, FIFO, socket or folder): give a track CSV file",
        )));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_FILE_BYTES + 1).read_to_end(&mut bytes))
        .map_err(io)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(TrackError::FileTooLarge {
            path: path.to_path_buf(),
            limit: MAX_FILE_BYTES,
        });
    }
    String::from_utf8(bytes).map_err(|e| {
        io(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text: {e}"),
        ))
    })
}

/// The centre-line points of a track CSV, checked row by row (see
/// [`Track::from_csv_str`]).
pub(super) fn parse_csv(text: &str, source: &str) -> Result<Vec<[f64; 2]>, TrackError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, line)| (i + 1, line))
        .filter(|(_, line)| !line.trim().is_empty());
    let expected = CSV_HEADER.join(",");
    let Some((line, header)) = lines.next() else {
        return Err(TrackError::BadHeader {
            file: source.to_owned(),
            line: 1,
            found: "(empty file)".to_owned(),
            expected,
        });
    };
    let header = header.trim_start_matches('\u{feff}').trim();
    let names = header.strip_prefix('#').unwrap_or(header);
    if !names.split(',').map(str::trim).eq(CSV_HEADER) {
        return Err(TrackError::BadHeader {
            file: source.to_owned(),
            line,
            found: header.to_owned(),
            expected,
        });
    }
    let mut points = Vec::new();
    for (line, row) in lines {
        let cells: Vec<&str> = row.split(',').map(str::trim).collect();
        if cells.len() != CSV_HEADER.len() {
            return Err(TrackError::WrongCellCount {
                file: source.to_owned(),
                line,
                found: cells.len(),
                expected: CSV_HEADER.len(),
            });
        }
        let mut values = [0.0_f64; 4];
        for ((value, cell), column) in values.iter_mut().zip(&cells).zip(CSV_HEADER) {
            *value = cell
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| TrackError::BadCell {
                    file: source.to_owned(),
                    line,
                    column: column.to_owned(),
                    text: (*cell).to_owned(),
                })?;
        }
        if let Some(column) = (2..4).find(|&c| values[c] < 0.0) {
            return Err(TrackError::NegativeWidth {
                file: source.to_owned(),
                line,
                column: CSV_HEADER[column].to_owned(),
                value: values[column],
            });
        }
        points.push([values[0], values[1]]);
        if points.len() > MAX_INPUT_POINTS {
            return Err(TrackError::TooMuch {
                file: source.to_owned(),
                what: format!("more than {MAX_INPUT_POINTS} points (line {line})"),
            });
        }
    }
    Ok(points)
}
