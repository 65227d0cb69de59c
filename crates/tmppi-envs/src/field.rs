//! A clearance field: the signed distance to the edge of a free region, sampled on a
//! 0.1 m lattice and interpolated bilinearly; the racing lane's test inside rollouts.
//!
//! For a region F (the lane: the points within w of the centre-line), the clearance
//! of p is f(p) = w − d(p, centre-line): positive inside F, negative outside, and
//! 1-Lipschitz. The field stores f, clamped to ±[`CLAMP`], at the lattice nodes; at a
//! point it interpolates the four nodes of its cell,
//!
//! f̂(p) = (1 − β)((1 − α) f₀₀ + α f₁₀) + β((1 − α) f₀₁ + α f₁₁),
//!
//! with (α, β) ∈ [0, 1)² the position inside the cell. Where f is smooth — within a
//! cell of the lane's edge, for a centre-line whose radius of curvature R exceeds the
//! half-width by more than a few cells — the error is at most h²/8 · (|f_xx| + |f_yy|)
//! ≤ h² / (4 (R − w)), under a millimetre for the built-in track (R ≥ 8 m, w = 2.6 m).
//! The planner calls a point free only where f̂(p) ≥ [`MARGIN`] = 0.01 m, so it never
//! calls a point off the lane free, and calls a point on it blocked only within
//! 0.01 m (plus that error) of the edge.
//!
//! Clamping keeps the construction local (a segment touches only the nodes within
//! w + [`CLAMP`] of it) and keeps the sign and the 1-Lipschitz bound; [`CLAMP`] is
//! large enough for [`ClearanceField::clearance`] to bound how far a point lies
//! outside F up to [`CLAMP`] − h√2.

use crate::Real;
use crate::bounds::Bounds;
use tmppi::{Flags, LANES, Lanes, Mask};

/// Node spacing h (m).
pub const CELL: Real = 0.1;
/// The field is clamped to ±this (m): enough for the sign to be right wherever the
/// interpolation reads it (≥ h√2 + [`MARGIN`]).
pub const CLAMP: Real = 0.25;
/// A point is free in the planner's view when its interpolated clearance is at least
/// this (m): the safe-side margin against interpolation and quantisation error.
pub const MARGIN: Real = 0.01;
/// The value of one quantisation step (m): node values are stored as i8 multiples of
/// it, within half a step (1 mm) of the exact clearance.
pub const STEP: Real = CLAMP / 127.0;

/// A clamped clearance field over a rectangle of whole cells from its lower corner;
/// points outside it, and NaN points, have clearance −[`CLAMP`] (blocked).
///
/// Storage: one `u32` per cell holding its four corners as i8 multiples of [`STEP`]
/// (bytes f₀₀, f₁₀, f₀₁, f₁₁), so that a point costs one load: the loads, not the
/// arithmetic, bound the test's speed. Past the cells the entries are blocked, and the
/// off-field index points there.
#[derive(Debug, Clone, PartialEq)]
pub struct ClearanceField {
    /// The lower corner of the cells.
    lo: [Real; 2],
    /// Cells along x and along y.
    cells: [usize; 2],
    /// `cells` as floats, for the location arithmetic.
    cells_real: [Real; 2],
    /// The index of points off the field: cells_x · cells_y, past the cells.
    off_field: u32,
    corners: Corners,
}

/// The cells' entries: for a field of fewer than [`SMALL`] cells (the built-in map's)
/// a table of that fixed size, whose masked index needs no bounds check, so that the
/// loads can be one gather; a table of the field's size otherwise, whose bounds-checked
/// loads cost about 5% of a racing planning step (`tmppi bench`, 2026-12-25).
#[derive(Debug, Clone, PartialEq)]
enum Corners {
    Small(Box<[u32; SMALL]>),
    Large(Box<[u32]>),
}

/// The entries of a small field's table: 2²⁰ (about 102 m square at 0.1 m).
const SMALL: usize = 1 << 20;

impl Corners {
    fn table(&self) -> &[u32] {
        match self {
            Corners::Small(t) => &t[..],
            Corners::Large(t) => t,
        }
    }
}

/// The most cells a field may have (512 MiB of storage): a map of about 1.16 km square
/// at 0.1 m. Indices stay far below 2³².
pub const MAX_CELLS: usize = 1 << 27;

/// The quantised −[`CLAMP`] at every corner: the entry for points off the field.
const BLOCKED_CELL: u32 = 0x8181_8181;

impl ClearanceField {
    /// The number of cells of a field over `bounds` (x, y): its sides in cells,
    /// rounded.
    pub fn cells_of(bounds: &Bounds) -> [usize; 2] {
        let [w, h] = bounds.size();
        [(w / CELL).round() as usize, (h / CELL).round() as usize]
    }

    /// The field of the union of the capsules of radius `half_width` around the
    /// `segments` a–b (the clearance of a node is the largest half_width − distance to
    /// a segment), over `bounds` (its sides rounded to whole cells from `bounds.lo`),
    /// of at most [`MAX_CELLS`] cells.
    pub fn of_capsules(
        bounds: Bounds,
        half_width: Real,
        segments: impl IntoIterator<Item = ([Real; 2], [Real; 2])>,
    ) -> Self {
        let cells = Self::cells_of(&bounds);
        let [cx, cy] = cells;
        assert!(
            cx >= 1 && cy >= 1 && cx * cy <= MAX_CELLS,
            "a clearance field of {cx} × {cy} cells: at least one, at most {MAX_CELLS}"
        );
        let nodes = [cx + 1, cy + 1];
        let mut values = vec![-CLAMP; nodes[0] * nodes[1]];
        for (a, b) in segments {
            raise_capsule(&mut values, nodes, bounds.lo, a, b, half_width);
        }
        let q = |i: usize, j: usize| {
            let v = (values[j * nodes[0] + i] / STEP)
                .round()
                .clamp(-127.0, 127.0);
            u32::from(v as i8 as u8)
        };
        let mut corners = vec![BLOCKED_CELL; (cx * cy + 1).max(SMALL)];
        for j in 0..cy {
            for i in 0..cx {
                corners[j * cx + i] =
                    q(i, j) | q(i + 1, j) << 8 | q(i, j + 1) << 16 | q(i + 1, j + 1) << 24;
            }
        }
        let corners = match corners.into_boxed_slice().try_into() {
            Ok(small) => Corners::Small(small),
            Err(large) => Corners::Large(large),
        };
        Self {
            lo: bounds.lo,
            cells,
            cells_real: [cx as Real, cy as Real],
            off_field: (cx * cy) as u32,
            corners,
        }
    }

    /// Nodes along x and along y (cells + 1).
    pub fn nodes(&self) -> [usize; 2] {
        [self.cells[0] + 1, self.cells[1] + 1]
    }

    /// The rectangle the cells cover (m).
    pub fn bounds(&self) -> Bounds {
        let [cx, cy] = self.cells;
        Bounds {
            lo: self.lo,
            hi: [
                self.lo[0] + cx as Real * CELL,
                self.lo[1] + cy as Real * CELL,
            ],
        }
    }

    /// The stored clearance of node (i, j), at lo + (i h, j h), in units of [`STEP`].
    pub fn quantised(&self, i: usize, j: usize) -> i8 {
        // The node is corner (i − ci, j − cj) of cell (ci, cj), the last cell at the
        // field's top and right edges.
        let [cx, cy] = self.cells;
        let (ci, cj) = (i.min(cx - 1), j.min(cy - 1));
        let corner = 2 * (j - cj) + (i - ci);
        (self.corners.table()[cj * cx + ci] >> (8 * corner)) as u8 as i8
    }

    /// The stored clearance of node (i, j) (m).
    pub fn node(&self, i: usize, j: usize) -> Real {
        Real::from(self.quantised(i, j)) * STEP
    }

    /// The interpolated clearance f̂(p) (m), clamped to ±[`CLAMP`]; −[`CLAMP`] off the
    /// field or for NaN.
    #[inline]
    pub fn clearance(&self, p: [Real; 2]) -> Real {
        self.clearance_lanes(p[0].into(), p[1].into())[0]
    }

    /// Whether `p` is blocked in the planner's view: f̂(p) < [`MARGIN`].
    #[inline]
    pub fn is_blocked(&self, p: [Real; 2]) -> bool {
        self.blocked_lanes(p[0].into(), p[1].into()).lane(0)
    }

    /// For each lane, the index of its cell (cells² off the field) and the position
    /// (α, β) inside the cell. Branch-free (masks, not bools), so it vectorises.
    #[inline(always)]
    fn locate_lanes(&self, x: Lanes, y: Lanes) -> ([u32; LANES], Lanes, Lanes) {
        let (ox, oy) = (-self.lo[0] * (1.0 / CELL), -self.lo[1] * (1.0 / CELL));
        let ([cx, cy], off_field) = (self.cells_real, self.off_field);
        let row = self.cells[0] as u32;
        let mut k = [0; LANES];
        let (mut alpha, mut beta) = (Lanes::ZERO, Lanes::ZERO);
        for l in 0..LANES {
            let u = x[l].mul_add(1.0 / CELL, ox);
            let v = y[l].mul_add(1.0 / CELL, oy);
            // All ones on the field, else 0; the comparisons are false for NaN, so a NaN
            // point is off the field. (Bit masks, not bools: with bools the compiler
            // turns the selects below into branches.)
            let inside = 0u32.wrapping_sub(
                u32::from(u >= 0.0) & u32::from(u < cx) & u32::from(v >= 0.0) & u32::from(v < cy),
            );
            // Off the field (NaN and infinities included) the position is 0, so the
            // interpolation of the −CLAMP corners stays −CLAMP instead of NaN.
            let u = Real::from_bits(u.to_bits() & inside);
            let v = Real::from_bits(v.to_bits() & inside);
            let (fu, fv) = (u.floor(), v.floor());
            // On the field ⌊u⌋ and ⌊v⌋ are whole numbers below 2²³, and adding 2²³ puts
            // them in the mantissa bits (an `as` cast would not vectorise).
            let whole = |f: Real| (f + 8_388_608.0).to_bits() - 0x4B00_0000;
            let index = whole(fv).wrapping_mul(row).wrapping_add(whole(fu));
            k[l] = (index & inside) | (off_field & !inside);
            alpha[l] = u - fu;
            beta[l] = v - fv;
        }
        (k, alpha, beta)
    }

    /// [`ClearanceField::clearance`] for [`LANES`] points at once. The location, the
    /// unpacking and the interpolation vectorise; the loads are one per lane.
    #[inline(always)]
    pub fn clearance_lanes(&self, x: Lanes, y: Lanes) -> Lanes {
        let (k, alpha, beta) = self.locate_lanes(x, y);
        let mut cell = [0u32; LANES];
        // The index is at most `off_field`, within the table; for a small table the
        // mask only tells the compiler so.
        match &self.corners {
            Corners::Small(table) => {
                for l in 0..LANES {
                    cell[l] = table[k[l] as usize & (SMALL - 1)];
                }
            }
            Corners::Large(table) => {
                for l in 0..LANES {
                    cell[l] = table[k[l] as usize];
                }
            }
        }
        // Byte b of the cell, sign-extended, in units of STEP (shifts on the 32-bit
        // word, so the unpacking stays in vector registers).
        let corner = |w: u32, b: u32| ((w << (24 - 8 * b)) as i32 >> 24) as Real;
        let mut clearance = Lanes::ZERO;
        for l in 0..LANES {
            let w = cell[l];
            let (f00, f10, f01, f11) = (corner(w, 0), corner(w, 1), corner(w, 2), corner(w, 3));
            let lower = alpha[l].mul_add(f10 - f00, f00);
            let upper = alpha[l].mul_add(f11 - f01, f01);
            clearance[l] = beta[l].mul_add(upper - lower, lower) * STEP;
        }
        clearance
    }

    /// [`ClearanceField::is_blocked`] for [`LANES`] points at once.
    #[inline(always)]
    #[allow(
        clippy::neg_cmp_op_on_partial_ord,
        reason = "NaN must compare as blocked"
    )]
    pub fn blocked_lanes(&self, x: Lanes, y: Lanes) -> Mask {
        let c = self.clearance_lanes(x, y);
        // "Not at least the margin": a NaN clearance, were there one, is blocked too.
        Mask::from_fn(|l| !(c[l] >= MARGIN))
    }
}

/// Raises the node values within `half_width` + [`CLAMP`] of the segment a–b to
/// half_width − distance to the segment, clamped.
fn raise_capsule(
    values: &mut [Real],
    nodes: [usize; 2],
    lo: [Real; 2],
    a: [Real; 2],
    b: [Real; 2],
    half_width: Real,
) {
    let reach = half_width + CLAMP;
    let to_node = |v: Real, d: usize| {
        ((v - lo[d]) / CELL)
            .round()
            .clamp(0.0, nodes[d] as Real - 1.0)
    };
    let range =
        |from: Real, to: Real, d: usize| to_node(from, d) as usize..=to_node(to, d) as usize;
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len_sq = ab[0] * ab[0] + ab[1] * ab[1];
    for j in range(a[1].min(b[1]) - reach, a[1].max(b[1]) + reach, 1) {
        let y = lo[1] + j as Real * CELL;
        let row = &mut values[j * nodes[0]..(j + 1) * nodes[0]];
        for i in range(a[0].min(b[0]) - reach, a[0].max(b[0]) + reach, 0) {
            let x = lo[0] + i as Real * CELL;
            let ap = [x - a[0], y - a[1]];
            let t = if len_sq > 0.0 {
                ((ap[0] * ab[0] + ap[1] * ab[1]) / len_sq).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = ((ap[0] - t * ab[0]).powi(2) + (ap[1] - t * ab[1]).powi(2)).sqrt();
            row[i] = row[i].max((half_width - d).clamp(-CLAMP, CLAMP));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tmppi::noise::Stream;

    /// A ring lane around the origin: centre-line radius 8, half-width 2.6, over
    /// [−12, 12]².
    fn ring() -> ClearanceField {
        ring_on(Bounds::square(12.0))
    }

    /// The ring's lane over `bounds`.
    fn ring_on(bounds: Bounds) -> ClearanceField {
        let n = 600;
        let at = |i: usize| {
            let a = i as f64 / n as f64 * std::f64::consts::TAU;
            [(8.0 * a.cos()) as Real, (8.0 * a.sin()) as Real]
        };
        ClearanceField::of_capsules(bounds, 2.6, (0..n).map(|i| (at(i), at((i + 1) % n))))
    }

    #[test]
    fn a_ring_lane_agrees_with_the_exact_distance_within_the_margin() {
        let field = ring();
        let mut rng = Stream::new(3);
        let mut edge_points = 0;
        for _ in 0..400_000 {
            // Most points within 5 cm of an edge of the lane.
            let r = if rng.uniform(0.0, 1.0) < 0.8 {
                let edge = if rng.uniform(0.0, 1.0) < 0.5 {
                    5.4
                } else {
                    10.6
                };
                edge + rng.uniform(-0.05, 0.05)
            } else {
                rng.uniform(0.0, 12.0)
            };
            let a = rng.uniform(0.0, std::f64::consts::TAU);
            let p = [(r * a.cos()) as Real, (r * a.sin()) as Real];
            // The polygon of 600 sides is within 0.2 mm of the circle.
            let d = ((f64::from(p[0]).powi(2) + f64::from(p[1]).powi(2)).sqrt() - 8.0).abs();
            let exact = (2.6 - d).clamp(-f64::from(CLAMP), f64::from(CLAMP));
            let estimate = f64::from(field.clearance(p));
            // Near the edge (away from the clamp's kinks) the interpolation is close.
            if exact.abs() < 0.1 {
                assert!(
                    (estimate - exact).abs() < 2e-3,
                    "{p:?}: {estimate} vs {exact}"
                );
                edge_points += 1;
            }
            if exact < -1e-3 {
                assert!(field.is_blocked(p), "{p:?} is off the lane but free");
            }
            if exact > MARGIN as f64 + 2e-3 {
                assert!(!field.is_blocked(p), "{p:?} is on the lane but blocked");
            }
        }
        assert!(edge_points > 250_000, "{edge_points}");
    }

    #[test]
    fn a_large_rectangle_gives_the_small_squares_clearance_on_the_same_lattice() {
        // The ring's lane on a 120 × 100 m field (1.2 million cells: the table of the
        // field's size) from the same lower corner as the 24 m square's (a fixed table).
        let small = ring();
        let bounds = Bounds {
            lo: [-12.0, -12.0],
            hi: [108.0, 88.0],
        };
        let large = ring_on(bounds);
        assert!(matches!(large.corners, Corners::Large(_)));
        assert!(matches!(small.corners, Corners::Small(_)));
        assert_eq!(ClearanceField::cells_of(&bounds), [1200, 1000]);
        let mut rng = Stream::new(5);
        for _ in 0..100_000 {
            let p = [
                rng.uniform(-11.9, 11.9) as Real,
                rng.uniform(-11.9, 11.9) as Real,
            ];
            assert_eq!(large.clearance(p), small.clearance(p), "{p:?}");
        }
        // Far corners of the rectangle: on it, blocked; past it, off the field.
        for p in [[107.0, 87.0], [108.5, 0.0], [0.0, 88.5], [-12.5, 0.0]] {
            assert!(large.is_blocked(p), "{p:?}");
            assert_eq!(large.clearance(p), -CLAMP, "{p:?}");
        }
    }

    #[test]
    fn off_field_and_nan_points_are_blocked() {
        let field = ring();
        assert!(!field.is_blocked([8.0, 0.0]));
        assert!(field.is_blocked([0.0, 0.0]));
        for p in [
            [12.0, 0.0],
            [0.0, -12.01],
            [Real::NAN, 8.0],
            [8.0, Real::INFINITY],
        ] {
            assert!(field.is_blocked(p), "{p:?}");
            assert_eq!(field.clearance(p), -CLAMP, "{p:?}");
        }
    }

    #[test]
    fn the_field_is_clamped_and_lipschitz() {
        let field = ring();
        let [nx, ny] = field.nodes();
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let here = field.node(i, j);
                assert!(here.abs() <= CLAMP);
                assert!((field.node(i + 1, j) - here).abs() <= CELL + STEP);
                assert!((field.node(i, j + 1) - here).abs() <= CELL + STEP);
            }
        }
        // Every cell's corners agree with its neighbours' (each node is stored up to
        // four times).
        let c = field.cells[0];
        for j in 1..field.cells[1] {
            for i in 1..c {
                let t = field.corners.table();
                let w = t[j * c + i];
                assert_eq!(w & 0xFF, t[j * c + i - 1] >> 8 & 0xFF);
                assert_eq!(w & 0xFF, t[(j - 1) * c + i] >> 16 & 0xFF);
            }
        }
    }
}
