//! The built-in track: a serpentine of straights and 8 m arcs generated in code, built
//! as any polyline is.

use std::f64::consts::{FRAC_PI_2, PI};

use super::Track;
use super::build::checked;

/// The step between the points of the generated built-in polyline, in metres.
const BUILTIN_STEP: f64 = 0.01;

impl Track {
    /// The built-in track, generated in code: a serpentine of four vertical straights
    /// joined by 8 m U-turns and closed by a bottom straight with two 8 m quarter turns,
    /// about 306.5 m long, run clockwise, with turns both ways.
    pub fn builtin() -> Track {
        checked(&builtin_polyline(), 1.0, "the built-in track")
            .expect("the built-in track is valid")
    }
}

/// A piece of the built-in track.
enum Piece {
    /// A straight from one point to another.
    Line([f64; 2], [f64; 2]),
    /// A circular arc from angle `start` (radians, about `centre`) through `sweep`
    /// (negative: clockwise).
    Arc {
        centre: [f64; 2],
        radius: f64,
        start: f64,
        sweep: f64,
    },
}

impl Piece {
    fn length(&self) -> f64 {
        match *self {
            Piece::Line(a, b) => (b[0] - a[0]).hypot(b[1] - a[1]),
            Piece::Arc { radius, sweep, .. } => radius * sweep.abs(),
        }
    }

    /// The point at fraction `t` ∈ [0, 1] of the piece.
    fn at(&self, t: f64) -> [f64; 2] {
        match *self {
            Piece::Line(a, b) => [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])],
            Piece::Arc {
                centre,
                radius,
                start,
                sweep,
            } => {
                let angle = start + t * sweep;
                [
                    centre[0] + radius * angle.cos(),
                    centre[1] + radius * angle.sin(),
                ]
            }
        }
    }
}

/// The pieces of the built-in serpentine, in driving order, starting at (−24, −24)
/// heading +y.
fn builtin_pieces() -> [Piece; 10] {
    const R: f64 = 8.0;
    let arc = |centre, start, sweep| Piece::Arc {
        centre,
        radius: R,
        start,
        sweep,
    };
    [
        Piece::Line([-24.0, -24.0], [-24.0, 24.0]),
        arc([-16.0, 24.0], PI, -PI),
        Piece::Line([-8.0, 24.0], [-8.0, -15.0]),
        arc([0.0, -15.0], PI, PI),
        Piece::Line([8.0, -15.0], [8.0, 24.0]),
        arc([16.0, 24.0], PI, -PI),
        Piece::Line([24.0, 24.0], [24.0, -24.0]),
        arc([16.0, -24.0], 0.0, -FRAC_PI_2),
        Piece::Line([16.0, -32.0], [-16.0, -32.0]),
        arc([-16.0, -24.0], -FRAC_PI_2, -FRAC_PI_2),
    ]
}

/// The built-in track as a dense closed polyline (no closing duplicate).
fn builtin_polyline() -> Vec<[f64; 2]> {
    let mut points = Vec::new();
    for piece in builtin_pieces() {
        let steps = (piece.length() / BUILTIN_STEP).ceil() as usize;
        points.extend((0..steps).map(|k| piece.at(k as f64 / steps as f64)));
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_pieces_join_up_smoothly() {
        let pieces = builtin_pieces();
        let total: f64 = pieces.iter().map(Piece::length).sum();
        assert!((total - (206.0 + 32.0 * std::f64::consts::PI)).abs() < 1e-9);
        for (k, piece) in pieces.iter().enumerate() {
            let next = &pieces[(k + 1) % pieces.len()];
            let (end, start) = (piece.at(1.0), next.at(0.0));
            assert!(
                (end[0] - start[0]).hypot(end[1] - start[1]) < 1e-9,
                "piece {k} ends at {end:?}, the next starts at {start:?}"
            );
        }
    }
}
