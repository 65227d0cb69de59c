//! Savitzky–Golay smoothing of a control sequence.
//!
//! Each output point is the value at that point of the least-squares polynomial of the
//! given order fitted to the `window` points around it. Near the ends the window is the
//! first (last) `window` points and the polynomial is evaluated off-centre (SciPy's
//! `mode="interp"`).

use crate::Real;

/// Precomputed Savitzky–Golay coefficients for one window and polynomial order.
#[derive(Debug, Clone)]
pub struct SavitzkyGolay {
    window: usize,
    /// `coefficients[p * window + j]`: weight of window point `j` in the value at
    /// window position `p`.
    coefficients: Vec<Real>,
}

impl SavitzkyGolay {
    /// Coefficients for an odd `window` and `order < window`.
    ///
    /// # Panics
    /// If `window` is even or `order >= window` (the config validates both first).
    pub fn new(window: usize, order: usize) -> Self {
        assert!(
            window % 2 == 1 && order < window,
            "invalid Savitzky–Golay window/order"
        );
        let half = (window / 2) as f64;
        let cols = order + 1;
        // Vandermonde matrix A (window × cols) on z = j − half.
        let a: Vec<f64> = (0..window)
            .flat_map(|j| (0..cols).map(move |p| (j as f64 - half).powi(p as i32)))
            .collect();
        // Normal matrix AᵀA (cols × cols) and its inverse by Gauss–Jordan elimination.
        let mut ata = vec![0.0; cols * cols];
        for r in 0..cols {
            for c in 0..cols {
                ata[r * cols + c] = (0..window).map(|j| a[j * cols + r] * a[j * cols + c]).sum();
            }
        }
        let inv = invert(ata, cols);
        // Fit coefficients: row p of (AᵀA)⁻¹Aᵀ gives polynomial coefficient p.
        let mut coefficients = vec![0.0; window * window];
        for pos in 0..window {
            let z = pos as f64 - half;
            for j in 0..window {
                let mut v = 0.0;
                for p in 0..cols {
                    let fit_pj: f64 = (0..cols).map(|q| inv[p * cols + q] * a[j * cols + q]).sum();
                    v += z.powi(p as i32) * fit_pj;
                }
                coefficients[pos * window + j] = v as Real;
            }
        }
        Self {
            window,
            coefficients,
        }
    }

    /// Window length.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Smooths the `m`-dimensional sequence `input` (n × m, row-major) into `output`
    /// (same shape). Sequences shorter than the window are copied unchanged.
    pub fn smooth(&self, input: &[Real], m: usize, output: &mut [Real]) {
        assert_eq!(input.len(), output.len());
        let n = input.len() / m;
        let w = self.window;
        if n < w {
            output.copy_from_slice(input);
            return;
        }
        let half = w / 2;
        for i in 0..n {
            let (start, pos) = if i < half {
                (0, i)
            } else if i + half >= n {
                (n - w, i + w - n)
            } else {
                (i - half, half)
            };
            let coeffs = &self.coefficients[pos * w..(pos + 1) * w];
            for d in 0..m {
                output[i * m + d] = coeffs
                    .iter()
                    .enumerate()
                    .map(|(j, &c)| c * input[(start + j) * m + d])
                    .sum();
            }
        }
    }
}

fn invert(mut a: Vec<f64>, n: usize) -> Vec<f64> {
    let mut inv: Vec<f64> = (0..n * n)
        .map(|i| f64::from(u8::from(i / n == i % n)))
        .collect();
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&x, &y| a[x * n + col].abs().total_cmp(&a[y * n + col].abs()))
            .expect("non-empty range");
        for k in 0..n {
            a.swap(col * n + k, pivot * n + k);
            inv.swap(col * n + k, pivot * n + k);
        }
        let d = a[col * n + col];
        for k in 0..n {
            a[col * n + k] /= d;
            inv[col * n + k] /= d;
        }
        for r in 0..n {
            if r != col {
                let f = a[r * n + col];
                for k in 0..n {
                    a[r * n + k] -= f * a[col * n + k];
                    inv[r * n + k] -= f * inv[col * n + k];
                }
            }
        }
    }
    inv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_coefficients_match_the_classic_table() {
        // Window 5, order 2 or 3: (−3, 12, 17, 12, −3) / 35.
        let sg = SavitzkyGolay::new(5, 3);
        let centre = &sg.coefficients[2 * 5..3 * 5];
        for (c, e) in centre.iter().zip([-3.0, 12.0, 17.0, 12.0, -3.0]) {
            assert!((c - e / 35.0).abs() < 1e-6, "{centre:?}");
        }
    }

    #[test]
    fn cubics_pass_through_unchanged() {
        let sg = SavitzkyGolay::new(5, 3);
        let input: Vec<Real> = (0..9)
            .flat_map(|i| {
                let t = i as Real * 0.3;
                [1.0 - 2.0 * t + 0.5 * t * t * t, t * t]
            })
            .collect();
        let mut out = vec![0.0; input.len()];
        sg.smooth(&input, 2, &mut out);
        for (a, b) in input.iter().zip(&out) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
    }

    #[test]
    fn noise_is_reduced() {
        let sg = SavitzkyGolay::new(5, 3);
        let input: Vec<Real> = (0..40)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let mut out = vec![0.0; input.len()];
        sg.smooth(&input, 1, &mut out);
        let energy_in: Real = input[5..35].iter().map(|x| x * x).sum();
        let energy_out: Real = out[5..35].iter().map(|x| x * x).sum();
        assert!(energy_out < 0.2 * energy_in);
    }
}
