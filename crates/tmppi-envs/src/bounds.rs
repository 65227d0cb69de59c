//! An axis-aligned rectangle of the plane: a task's map, the region obstacles are
//! drawn in, the area a clearance field covers.

use crate::Real;

/// The rectangle [lo₀, hi₀] × [lo₁, hi₁] (m).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Bounds {
    /// The lower corner (x, y).
    pub lo: [Real; 2],
    /// The upper corner (x, y).
    pub hi: [Real; 2],
}

impl Bounds {
    /// The square [−half, half]².
    pub const fn square(half: Real) -> Self {
        Self {
            lo: [-half, -half],
            hi: [half, half],
        }
    }

    /// The smallest rectangle holding `points` (x, y).
    pub fn around(points: impl IntoIterator<Item = [Real; 2]>) -> Self {
        let (mut lo, mut hi) = ([Real::INFINITY; 2], [Real::NEG_INFINITY; 2]);
        for p in points {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        Self { lo, hi }
    }

    /// The side lengths (x, y).
    pub fn size(&self) -> [Real; 2] {
        [self.hi[0] - self.lo[0], self.hi[1] - self.lo[1]]
    }

    /// The same rectangle grown by `margin` on every side.
    pub fn grown(&self, margin: Real) -> Self {
        Self {
            lo: [self.lo[0] - margin, self.lo[1] - margin],
            hi: [self.hi[0] + margin, self.hi[1] + margin],
        }
    }

    /// The smallest square with the same centre holding this rectangle (for pictures).
    pub fn square_around(&self) -> Self {
        let [w, h] = self.size();
        let half = w.max(h) / 2.0;
        let c = [
            (self.lo[0] + self.hi[0]) / 2.0,
            (self.lo[1] + self.hi[1]) / 2.0,
        ];
        Self {
            lo: [c[0] - half, c[1] - half],
            hi: [c[0] + half, c[1] + half],
        }
    }
}
