//! Random streams: every sample has its own, derived from (seed, step, iteration, sample),
//! so the noise never depends on the thread that draws it.
//!
//! - [`Stream`]: SplitMix64 in counter mode, draw i of key k being the 64-bit word
//!   mix64(k + (i + 1)γ). The maps, the initial states and the training's shuffles
//!   use it.
//! - [`NormalStream`]: the planner's Gaussian noise. Its state is xoshiro128+'s four
//!   32-bit words, seeded with the first two words of the key's [`Stream`]; each
//!   normal pair takes two draws, whose top 24 bits feed Box–Muller (a radius from one,
//!   an angle from the other), evaluated with branch-free polynomials (no libm). The
//!   generator has no multiply and runs on 32-bit lanes (64-bit multiplies are three
//!   32-bit ones on AVX2), so [`fill_normal_lanes`] draws [`LANES`] streams at once in
//!   SIMD and equals [`NormalStream::fill`] lane by lane, bit for bit.

use crate::fastmath::{rotate_quadrant, sin_cos_reduced};
use crate::{LANES, Lanes, Real};

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The SplitMix64 finaliser: a bijective 64-bit mixer with full avalanche.
#[inline(always)]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The key of one sample's stream: a hash of the seed, the planning step, the iteration
/// inside the step and the sample index.
#[inline(always)]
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
}

/// The planner's normal noise for one sample (see the [module docs](self)): xoshiro128+
/// seeded from a [`stream_key`], two draws per Box–Muller pair.
#[derive(Debug, Clone)]
pub struct NormalStream {
    state: [u32; 4],
}

impl NormalStream {
    /// The stream of `key`: its state is the first two words of `Stream::new(key)`,
    /// which are never both zero (mix64 is a bijection and its inputs differ).
    #[inline(always)]
    pub fn new(key: u64) -> Self {
        Self {
            state: seed_state(key),
        }
    }

    /// The next standard normal pair.
    #[inline]
    pub fn normal_pair(&mut self) -> (Real, Real) {
        let [s0, s1, s2, s3] = &mut self.state;
        let radial = xoshiro_step([s0, s1, s2, s3]) >> 8;
        let angular = xoshiro_step([s0, s1, s2, s3]) >> 8;
        box_muller(radial, angular)
    }

    /// Fills `out` with standard normal draws, a pair at a time (an odd last entry takes
    /// the first of a pair).
    #[inline]
    pub fn fill(&mut self, out: &mut [Real]) {
        let mut pairs = out.chunks_exact_mut(2);
        for pair in &mut pairs {
            (pair[0], pair[1]) = self.normal_pair();
        }
        if let [last] = pairs.into_remainder() {
            *last = self.normal_pair().0;
        }
    }
}

/// xoshiro128+'s state for `key`: the first two words of `Stream::new(key)`, low half
/// first.
#[inline(always)]
fn seed_state(key: u64) -> [u32; 4] {
    let mut words = Stream::new(key);
    let (a, b) = (words.next_u64(), words.next_u64());
    [a as u32, (a >> 32) as u32, b as u32, (b >> 32) as u32]
}

/// One step of xoshiro128+ (Blackman and Vigna) on the state words s₀…s₃: the output
/// s₀ + s₃, whose top 24 bits are the ones used. Shifts, xors, a rotation and an add,
/// so a loop of it over lanes is the same instructions on 32-bit lanes.
#[inline(always)]
fn xoshiro_step([s0, s1, s2, s3]: [&mut u32; 4]) -> u32 {
    let result = s0.wrapping_add(*s3);
    let t = *s1 << 9;
    *s2 ^= *s0;
    *s3 ^= *s1;
    *s1 ^= *s2;
    *s0 ^= *s3;
    *s2 ^= t;
    *s3 = s3.rotate_left(11);
    result
}

/// ln x for positive normal x: x = 2^e·m with m in [√½, √2), and ln m = y·P(y) for
/// y = m − 1 with P of degree 7, least-squares fitted on Chebyshev nodes (absolute error
/// below 10⁻⁷ in f32; no division). P is evaluated by Estrin's scheme (pairs, then
/// pairs of pairs), whose chain of dependent operations is half of Horner's: ln is the
/// longest chain of a Box–Muller pair.
#[inline(always)]
fn ln_unit(x: Real) -> Real {
    const P: [Real; 8] = [
        0.999_999_94,
        -0.500_003_6,
        0.333_351_14,
        -0.249_700_71,
        0.198_985_65,
        -0.172_470_14,
        0.162_341_9,
        -0.101_340_57,
    ];
    let bits = x.to_bits();
    let exponent = ((bits >> 23) as i32 - 127) as Real;
    let m = Real::from_bits((bits & 0x007F_FFFF) | 0x3F80_0000);
    let high = m > std::f32::consts::SQRT_2;
    let m = if high { 0.5 * m } else { m };
    let exponent = if high { exponent + 1.0 } else { exponent };
    let y = m - 1.0;
    let y2 = y * y;
    let y4 = y2 * y2;
    let low = y2.mul_add(P[3].mul_add(y, P[2]), P[1].mul_add(y, P[0]));
    let high = y2.mul_add(P[7].mul_add(y, P[6]), P[5].mul_add(y, P[4]));
    exponent.mul_add(std::f32::consts::LN_2, y * y4.mul_add(high, low))
}

/// Box–Muller on a radial and an angular 24-bit integer: u₁ ∈ (0, 1] from the first,
/// an angle from the second (2 bits pick the quadrant, 22 the angle inside it).
#[inline(always)]
fn box_muller(radial: u32, angular: u32) -> (Real, Real) {
    const SCALE_24: Real = 1.0 / (1u32 << 24) as Real;
    const SCALE_22: Real = 1.0 / (1u32 << 22) as Real;
    let u1 = (radial as i32 as Real + 1.0) * SCALE_24;
    let r = (-2.0 * ln_unit(u1)).sqrt();
    // θ uniform in [−π/4, π/4) and a quarter turn q: φ = θ + qπ/2 is uniform on the circle.
    let theta =
        ((angular & 0x3F_FFFF) as i32 as Real * SCALE_22 - 0.5) * std::f32::consts::FRAC_PI_2;
    let (s, c) = sin_cos_reduced(theta);
    let (s, c) = rotate_quadrant(s, c, angular >> 22);
    (r * c, r * s)
}

/// Fills `out[j][l]` with draw j of the stream `keys[l]`: lane l of the result equals
/// `NormalStream::new(keys[l]).fill(..)` bit for bit, computed for all lanes at once.
#[inline(always)]
pub fn fill_normal_lanes(keys: &[u64; LANES], out: &mut [Lanes]) {
    let mut state = [[0u32; LANES]; 4];
    for (l, &key) in keys.iter().enumerate() {
        for (word, seed) in state.iter_mut().zip(seed_state(key)) {
            word[l] = seed;
        }
    }
    let (pairs, rest) = out.as_chunks_mut::<2>();
    for [first, second] in pairs.iter_mut() {
        draw_lanes(&mut state, first, second);
    }
    if let [last] = rest {
        draw_lanes(&mut state, last, &mut Lanes::default());
    }
}

/// The next normal pair of each lane's stream. The generator's integer steps and the
/// float Box–Muller run as separate loops, so each gets its own vector width.
#[inline(always)]
fn draw_lanes(state: &mut [[u32; LANES]; 4], first: &mut Lanes, second: &mut Lanes) {
    let (mut radial, mut angular) = ([0u32; LANES], [0u32; LANES]);
    let [s0, s1, s2, s3] = state;
    for l in 0..LANES {
        radial[l] = xoshiro_step([&mut s0[l], &mut s1[l], &mut s2[l], &mut s3[l]]) >> 8;
        angular[l] = xoshiro_step([&mut s0[l], &mut s1[l], &mut s2[l], &mut s3[l]]) >> 8;
    }
    for l in 0..LANES {
        (first[l], second[l]) = box_muller(radial[l], angular[l]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_have_unit_moments() {
        let mut buf = vec![0.0; 200_000];
        NormalStream::new(stream_key(7, 0, 0, 0)).fill(&mut buf);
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
    fn first_draws_across_streams_are_standard_normal() {
        // The seeding, not one stream's run: the first pair of 100 000 samples' streams.
        let n = 100_000;
        let draws: Vec<f64> = (0..n)
            .flat_map(|k| {
                let (a, b) = NormalStream::new(stream_key(9, 4, 1, k)).normal_pair();
                [f64::from(a), f64::from(b)]
            })
            .collect();
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / draws.len() as f64;
        let beyond_2 = draws.iter().filter(|x| x.abs() > 2.0).count() as f64 / draws.len() as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
        // P(|z| > 2) = 0.0455.
        assert!((beyond_2 - 0.0455).abs() < 0.003, "tail share {beyond_2}");
    }

    #[test]
    fn lanes_equal_scalar_streams() {
        let keys: [u64; LANES] = std::array::from_fn(|l| stream_key(1, 2, 0, l as u64));
        for len in [1, 2, 3, 4, 5, 7, 40, 41] {
            let mut lanes = vec![Lanes::ZERO; len];
            fill_normal_lanes(&keys, &mut lanes);
            for (l, &key) in keys.iter().enumerate() {
                let mut scalar = vec![0.0; len];
                NormalStream::new(key).fill(&mut scalar);
                for j in 0..len {
                    assert_eq!(
                        lanes[j][l].to_bits(),
                        scalar[j].to_bits(),
                        "draw {j} lane {l}"
                    );
                }
            }
        }
    }

    #[test]
    fn ln_is_accurate_on_the_grid_of_uniforms() {
        let mut worst: f64 = 0.0;
        for i in (1..=1u32 << 24)
            .step_by(97)
            .chain([1, 2, (1 << 24) - 1, 1 << 24])
        {
            let x = i as Real / (1u32 << 24) as Real;
            let exact = f64::from(x).ln();
            worst = worst.max((f64::from(ln_unit(x)) - exact).abs() / exact.abs().max(1e-3));
        }
        // About three f32 ulps (Estrin's order rounds a little more than Horner's, which
        // stayed below 3·10⁻⁷).
        assert!(worst < 4e-7, "worst error {worst}");
        assert!(ln_unit(1.0).abs() < 1e-7);
    }

    #[test]
    fn the_angles_cover_the_circle_uniformly() {
        // Each quarter of the circle gets a quarter of the draws.
        let mut s = NormalStream::new(3);
        let mut quarters = [0usize; 4];
        let n = 100_000;
        for _ in 0..n {
            let (x, y) = s.normal_pair();
            quarters[usize::from(x < 0.0) * 2 + usize::from(y < 0.0)] += 1;
        }
        for q in quarters {
            assert!((q as f64 / n as f64 - 0.25).abs() < 0.01, "{quarters:?}");
        }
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
        NormalStream::new(stream_key(3, 5, 0, 10)).fill(&mut a);
        NormalStream::new(stream_key(3, 5, 0, 11)).fill(&mut b);
        let corr = a.iter().zip(&b).map(|(&x, &y)| (x * y) as f64).sum::<f64>() / n as f64;
        assert!(corr.abs() < 0.03, "correlation {corr}");
    }
}
