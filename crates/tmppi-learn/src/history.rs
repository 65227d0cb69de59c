//! The last k feature vectors, oldest first: what the transformer reads.

use tmppi::Real;

/// A sliding window of the last `k` feature vectors. The first vector pushed after a
/// reset fills the whole window (the study's padding at the episode start).
#[derive(Debug, Clone)]
pub struct FeatureHistory {
    k: usize,
    dim: usize,
    /// k × dim, oldest first.
    window: Vec<Real>,
    filled: bool,
}

impl FeatureHistory {
    /// An empty history of `k` vectors of length `dim`.
    pub fn new(k: usize, dim: usize) -> Self {
        Self {
            k,
            dim,
            window: vec![0.0; k * dim],
            filled: false,
        }
    }

    /// Forgets everything (the next push fills the window again).
    pub fn reset(&mut self) {
        self.filled = false;
    }

    /// Appends the newest feature vector, dropping the oldest.
    ///
    /// # Panics
    /// If `features` does not have the history's dimension.
    pub fn push(&mut self, features: &[Real]) {
        assert_eq!(
            features.len(),
            self.dim,
            "feature vector of the wrong length"
        );
        if self.filled {
            self.window.copy_within(self.dim.., 0);
            let start = (self.k - 1) * self.dim;
            self.window[start..].copy_from_slice(features);
        } else {
            for slot in self.window.chunks_exact_mut(self.dim) {
                slot.copy_from_slice(features);
            }
            self.filled = true;
        }
    }

    /// The window, k × dim row-major, oldest first.
    pub fn window(&self) -> &[Real] {
        &self.window
    }

    /// k.
    pub fn len(&self) -> usize {
        self.k
    }

    /// Whether k = 0.
    pub fn is_empty(&self) -> bool {
        self.k == 0
    }

    /// Length of one feature vector.
    pub fn dim(&self) -> usize {
        self.dim
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pads_with_the_first_then_slides() {
        let mut h = FeatureHistory::new(3, 2);
        h.push(&[1.0, 10.0]);
        assert_eq!(h.window(), &[1.0, 10.0, 1.0, 10.0, 1.0, 10.0]);
        h.push(&[2.0, 20.0]);
        assert_eq!(h.window(), &[1.0, 10.0, 1.0, 10.0, 2.0, 20.0]);
        h.push(&[3.0, 30.0]);
        h.push(&[4.0, 40.0]);
        assert_eq!(h.window(), &[2.0, 20.0, 3.0, 30.0, 4.0, 40.0]);
        h.reset();
        h.push(&[5.0, 50.0]);
        assert_eq!(h.window(), &[5.0, 50.0, 5.0, 50.0, 5.0, 50.0]);
    }
}
