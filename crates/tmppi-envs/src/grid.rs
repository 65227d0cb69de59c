//! A rasterised occupancy grid (0.1 m cells): the O(1) collision test inside rollouts.
//!
//! The grid is conservative: a cell is free only when every point in it is free in the
//! analytic test, so the planner never trusts a state that the true test calls a
//! collision. It agrees with the analytic test everywhere except within one cell
//! diagonal (≈ 0.14 m) of a boundary, on the safe side.

use crate::Real;
use tmppi::fastmath::floor;
use tmppi::{LANES, Lanes, Mask};

/// Side of one cell (m).
pub const CELL: Real = 0.1;
/// Half the diagonal of a cell (m): the farthest a point of a cell lies from its centre.
pub const HALF_DIAGONAL: Real = CELL * std::f32::consts::SQRT_2 / 2.0;

/// A square grid over [−half, half]²; points outside it count as blocked.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    half_size: Real,
    side: usize,
    blocked: Vec<bool>,
}

impl OccupancyGrid {
    /// An all-free grid over [−half_size, half_size]².
    pub fn free(half_size: Real) -> Self {
        let side = (2.0 * half_size / CELL).round() as usize;
        // Cell indices are computed in f32, exact below 2²³.
        assert!(
            side * side <= 1 << 23,
            "a grid of {side}² cells is too large"
        );
        Self {
            half_size,
            side,
            blocked: vec![false; side * side],
        }
    }

    /// Cells per side.
    pub fn side(&self) -> usize {
        self.side
    }

    /// Half the side of the covered square (m).
    pub fn half_size(&self) -> Real {
        self.half_size
    }

    /// Whether each cell is blocked, row by row: cell (i, j) is `cells()[j * side + i]`.
    pub fn cells(&self) -> &[bool] {
        &self.blocked
    }

    /// The centre of cell (i, j) (i along x).
    #[inline]
    pub fn cell_centre(&self, i: usize, j: usize) -> [Real; 2] {
        [
            -self.half_size + (i as Real + 0.5) * CELL,
            -self.half_size + (j as Real + 0.5) * CELL,
        ]
    }

    /// The cell index of (x, y), or −1 off the grid, branch-free.
    #[inline(always)]
    fn cell_index(&self, x: Real, y: Real) -> i32 {
        let i = (x + self.half_size) * (1.0 / CELL);
        let j = (y + self.half_size) * (1.0 / CELL);
        let side = self.side as Real;
        // The comparisons are false for NaN, so a NaN point is off the grid.
        let inside = (i >= 0.0) & (i < side) & (j >= 0.0) & (j < side);
        // On the grid, k = ⌊j⌋·side + ⌊i⌋ < side² ≤ 2²³ is exact in f32, and k + 2²³ has
        // k in its mantissa bits (an `as` cast would not vectorise).
        let k = floor(j) * side + floor(i);
        let k = (k + 8_388_608.0).to_bits() as i32 - 0x4B00_0000;
        if inside { k } else { -1 }
    }

    /// [`Self::cell_index`] of each lane. Not inlined: on its own it vectorises, while
    /// inlined next to the per-lane lookups it is scalarised.
    #[inline(never)]
    fn cell_lanes(&self, x: &Lanes, y: &Lanes) -> [i32; LANES] {
        std::array::from_fn(|l| self.cell_index(x[l], y[l]))
    }

    /// Whether the cell `k` (from `cell_index`) is blocked; off the grid is.
    #[inline(always)]
    fn cell_blocked(&self, k: i32) -> bool {
        // −1 wraps to a huge index: off the grid.
        self.blocked.get(k as usize).copied().unwrap_or(true)
    }

    /// Whether `p` is blocked (O(1)); points off the grid are blocked.
    #[inline]
    pub fn is_blocked(&self, p: [Real; 2]) -> bool {
        self.cell_blocked(self.cell_index(p[0], p[1]))
    }

    /// [`OccupancyGrid::is_blocked`] for [`LANES`] points at once: 1 where point
    /// (x[l], y[l]) is blocked, else 0. The index arithmetic vectorises; the lookups are
    /// one load per lane.
    #[inline(always)]
    pub fn blocked_lanes(&self, x: &Lanes, y: &Lanes) -> Mask {
        let cells = self.cell_lanes(x, y);
        std::array::from_fn(|l| u32::from(self.cell_blocked(cells[l])))
    }

    /// Frees every cell.
    pub fn clear(&mut self) {
        self.blocked.fill(false);
    }

    /// Copies the cells of `other` (same size) into this grid.
    pub fn copy_from(&mut self, other: &OccupancyGrid) {
        self.blocked.copy_from_slice(&other.blocked);
    }

    /// Sets every cell whose centre satisfies `predicate` to `value`, visiting only the
    /// cells of the box [lo, hi].
    fn set_where(
        &mut self,
        lo: [Real; 2],
        hi: [Real; 2],
        value: bool,
        predicate: impl Fn([Real; 2]) -> bool,
    ) {
        let to_cell = |v: Real| ((v + self.half_size) / CELL).floor();
        let max = self.side as Real - 1.0;
        let (i0, i1) = (
            to_cell(lo[0]).clamp(0.0, max) as usize,
            to_cell(hi[0]).clamp(0.0, max) as usize,
        );
        let (j0, j1) = (
            to_cell(lo[1]).clamp(0.0, max) as usize,
            to_cell(hi[1]).clamp(0.0, max) as usize,
        );
        let half = self.half_size;
        for j in j0..=j1 {
            let y = self.cell_centre(0, j)[1];
            let row = &mut self.blocked[j * self.side..(j + 1) * self.side];
            // Branch-free with i32 indices (which convert to f32 in SIMD), so the row
            // vectorises. The sides are at most 2¹², so the casts are exact.
            for (i, cell) in (i0 as i32..).zip(&mut row[i0..=i1]) {
                let x = -half + (i as Real + 0.5) * CELL;
                let hit = predicate([x, y]);
                *cell = (*cell & !hit) | (value & hit);
            }
        }
    }

    /// Blocks every cell that reaches into the closed disc (its centre within
    /// radius + half a diagonal).
    pub fn block_disc(&mut self, centre: [Real; 2], radius: Real) {
        self.set_disc(centre, radius + HALF_DIAGONAL, true);
    }

    /// Frees every cell that lies wholly inside the closed disc (its centre within
    /// radius − half a diagonal).
    pub fn free_disc(&mut self, centre: [Real; 2], radius: Real) {
        self.set_disc(centre, radius - HALF_DIAGONAL, false);
    }

    /// Sets every cell whose centre lies within `radius` of `centre` to `blocked`.
    fn set_disc(&mut self, centre: [Real; 2], radius: Real, blocked: bool) {
        let r2 = radius * radius;
        self.set_where(
            [centre[0] - radius, centre[1] - radius],
            [centre[0] + radius, centre[1] + radius],
            blocked,
            |p| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) <= r2,
        );
    }

    /// A grid with every cell blocked.
    pub fn blocked(half_size: Real) -> Self {
        let mut g = Self::free(half_size);
        g.blocked.fill(true);
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tmppi::noise::Stream;

    #[test]
    fn discs_agree_with_the_analytic_test_and_err_on_the_safe_side() {
        let mut grid = OccupancyGrid::free(10.0);
        let discs = [[1.0, 2.0], [-3.3, 4.7], [9.5, -9.5]];
        for d in discs {
            grid.block_disc(d, 1.0);
        }
        let mut lane = OccupancyGrid::blocked(10.0);
        lane.free_disc([0.0, 0.0], 5.0);
        let mut rng = Stream::new(5);
        let margin = 2.0 * HALF_DIAGONAL + 1e-4;
        let mut checked = 0;
        for _ in 0..200_000 {
            let p = [
                rng.uniform(-10.0, 10.0) as Real,
                rng.uniform(-10.0, 10.0) as Real,
            ];
            let nearest = discs
                .iter()
                .map(|d| ((p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2)).sqrt())
                .fold(Real::INFINITY, Real::min);
            let in_disc = nearest <= 1.0;
            // Conservative: free in the grid implies free in the analytic test.
            if !grid.is_blocked(p) {
                assert!(!in_disc, "{p:?} is inside a disc but its cell is free");
            }
            let from_origin = (p[0] * p[0] + p[1] * p[1]).sqrt();
            if !lane.is_blocked(p) {
                assert!(
                    from_origin <= 5.0,
                    "{p:?} is outside the lane but its cell is free"
                );
            }
            // And exact away from the boundaries.
            if (nearest - 1.0).abs() > margin && (from_origin - 5.0).abs() > margin {
                assert_eq!(grid.is_blocked(p), in_disc, "{p:?} at {nearest}");
                assert_eq!(lane.is_blocked(p), from_origin > 5.0, "{p:?}");
                checked += 1;
            }
        }
        assert!(checked > 180_000);
    }

    #[test]
    fn off_grid_and_nan_points_are_blocked() {
        let grid = OccupancyGrid::free(10.0);
        assert!(!grid.is_blocked([0.0, 0.0]));
        assert!(!grid.is_blocked([-10.0, 9.99]));
        assert!(grid.is_blocked([10.0, 0.0]));
        assert!(grid.is_blocked([0.0, -10.01]));
        assert!(grid.is_blocked([Real::NAN, 0.0]));
        let mut g = OccupancyGrid::blocked(10.0);
        g.free_disc([0.0, 0.0], 1.0);
        assert!(!g.is_blocked([0.5, 0.5]) && g.is_blocked([2.0, 0.0]));
    }
}
