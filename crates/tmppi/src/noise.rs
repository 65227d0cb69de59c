//! Counter-based Gaussian noise: every sample has its own random stream, derived from
//! (seed, step, iteration, sample), so the noise never depends on the thread that draws it.

use crate::Real;

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The SplitMix64 finaliser: a bijective 64-bit mixer with full avalanche.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The key of one sample's stream: a hash of the seed, the planning step, the iteration
/// inside the step and the sample index.
#[inline]
pub fn stream_key(seed: u64, step: u64, iteration: u64, sample: u64) -> u64 {
    let mut h = mix64(seed ^ 0x5851_F42D_4C95_7F2D);
    h = mix64(h ^ step.wrapping_mul(GOLDEN_GAMMA));
    h = mix64(h ^ iteration.wrapping_mul(0xD1B5_4A32_D192_ED03));
    mix64(h ^ sample.wrapping_mul(0xA24B_AED4_963E_E407))
}

/// A SplitMix64 stream in counter mode: draw `i` is `mix64(key + (i + 1)·γ)`.
#[derive(Debug, Clone)]
pub struct Stream {
    state: u64,
}

impl Stream {
    /// The stream of `key` (see [`stream_key`]).
    #[inline]
    pub fn new(key: u64) -> Self {
        Self { state: key }
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// A uniform draw in [0, 1) with 53 random bits.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform draw in [low, high).
    #[inline]
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.next_f64()
    }

    /// Two independent standard normal draws (Box–Muller on two 24-bit uniforms taken
    /// from one 64-bit draw).
    #[inline]
    pub fn normal_pair(&mut self) -> (Real, Real) {
        const SCALE: Real = 1.0 / (1u32 << 24) as Real;
        let bits = self.next_u64();
        // u1 in (0, 1] so that ln(u1) is finite; u2 in [0, 1).
        let u1 = ((bits >> 40) as Real + 1.0) * SCALE;
        let u2 = ((bits >> 16) & 0xFF_FFFF) as Real * SCALE;
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f32::consts::TAU * u2).sin_cos();
        (r * c, r * s)
    }

    /// Fills `out` with standard normal draws.
    #[inline]
    pub fn fill_normal(&mut self, out: &mut [Real]) {
        let mut pairs = out.chunks_exact_mut(2);
        for pair in &mut pairs {
            let (a, b) = self.normal_pair();
            pair[0] = a;
            pair[1] = b;
        }
        if let [last] = pairs.into_remainder() {
            *last = self.normal_pair().0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_have_unit_moments() {
        let mut s = Stream::new(stream_key(7, 0, 0, 0));
        let mut buf = vec![0.0; 200_000];
        s.fill_normal(&mut buf);
        let n = buf.len() as f64;
        let mean = buf.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = buf.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        let kurt = buf.iter().map(|&x| (x as f64 - mean).powi(4)).sum::<f64>() / n / var / var;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        assert!(buf.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn uniforms_cover_the_interval() {
        let mut s = Stream::new(11);
        let draws: Vec<f64> = (0..10_000).map(|_| s.uniform(2.0, 5.0)).collect();
        assert!(draws.iter().all(|&x| (2.0..5.0).contains(&x)));
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!((mean - 3.5).abs() < 0.05, "mean {mean}");
    }

    #[test]
    fn streams_differ_by_every_key_part() {
        let base = stream_key(1, 2, 3, 4);
        for other in [
            stream_key(0, 2, 3, 4),
            stream_key(1, 0, 3, 4),
            stream_key(1, 2, 0, 4),
            stream_key(1, 2, 3, 0),
        ] {
            assert_ne!(base, other);
        }
    }

    #[test]
    fn neighbouring_streams_are_uncorrelated() {
        let n = 20_000;
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        Stream::new(stream_key(3, 5, 0, 10)).fill_normal(&mut a);
        Stream::new(stream_key(3, 5, 0, 11)).fill_normal(&mut b);
        let corr = a.iter().zip(&b).map(|(&x, &y)| (x * y) as f64).sum::<f64>() / n as f64;
        assert!(corr.abs() < 0.03, "correlation {corr}");
    }
}
