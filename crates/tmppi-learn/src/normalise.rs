//! Per-feature quantile normalisation to a uniform distribution on [0, 1].
//!
//! [`QuantileNormaliser`] is the transform of scikit-learn's
//! `QuantileTransformer(output_distribution="uniform")`: each feature is mapped through its
//! empirical distribution function, estimated by `n` quantiles of the training data, so that
//! the training data comes out roughly uniform on [0, 1] whatever its original scale or skew.
//! The transformer that warm-starts the controller sees its inputs (feature vectors) and
//! produces its outputs (control sequences) in this normalised space; [`QuantileNormaliser::inverse`]
//! maps the outputs back.
//!
//! # Fit
//!
//! For each feature, on `N` rows, `n = min(max_quantiles, max(N, 2))` quantiles are kept: the
//! reference levels are `r_i = i / (n - 1)` and `q_i` is the `100 r_i`-th percentile of the
//! feature's values with linear interpolation between order statistics (numpy's default
//! `np.percentile` method). The quantiles are non-decreasing; repeated values in the data give
//! runs of equal quantiles ("ties").
//!
//! # Transform and inverse
//!
//! Both maps are piecewise linear between the same knots `(q_i, r_i)`, so inside the fitted
//! range the inverse undoes the transform up to `f32` rounding:
//!
//! * `transform`: a value below `q_0` gives 0, above `q_{n-1}` gives 1; a value strictly between
//!   two distinct consecutive quantiles is interpolated linearly; a value equal to a run of tied
//!   quantiles `q_a = … = q_b` gives the middle of the run's references, `(r_a + r_b) / 2`
//!   (scikit-learn averages the interpolation from both ends to the same effect). A constant
//!   feature therefore gives 0.5 at its constant, 0 below and 1 above.
//! * `inverse`: `u` is clipped to [0, 1] and interpolated linearly over `(r_i, q_i)`; a constant
//!   feature gives its constant.
//!
//! NaN maps to NaN in both directions (callers validate their inputs); infinities map like any
//! value outside the range. Neither map allocates: a value costs one binary search over its
//! feature's quantiles (two when it hits a quantile exactly).
//!
//! # Files
//!
//! The normaliser is stored as JSON, `{"version":1,"quantiles":[[…],…]}`, one array of quantiles
//! per feature, inside the dataset's and the model's `normaliser.json`
//! ([`crate::dataset::Normalisers`]). Deserialising it validates it, as
//! [`QuantileNormaliser::from_json`] does.

/// Version of the JSON format written by [`QuantileNormaliser::to_json`].
const FORMAT_VERSION: u32 = 1;

/// A fitted per-feature quantile transform to the uniform distribution on [0, 1].
///
/// Build one with [`QuantileNormaliser::fit`] or read one with serde (it validates);
/// every instance holds, for each feature, at least 2 and at most
/// [`QuantileNormaliser::MAX_QUANTILES`] finite, non-decreasing quantiles.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "NormaliserFile")]
pub struct QuantileNormaliser {
    /// Format version; always [`FORMAT_VERSION`] once validated.
    version: u32,
    /// `quantiles[j]` are the quantiles of feature `j`, non-decreasing, finite, length ≥ 2.
    quantiles: Vec<Vec<f32>>,
}

/// The unvalidated shape of the JSON file, which deserialisation goes through.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NormaliserFile {
    version: u32,
    quantiles: Vec<Vec<f32>>,
}

impl TryFrom<NormaliserFile> for QuantileNormaliser {
    type Error = NormaliseError;

    fn try_from(file: NormaliserFile) -> Result<Self, Self::Error> {
        validate(file, "serialised data")
    }
}

/// What can go wrong when fitting or reading a [`QuantileNormaliser`] (the model and the
/// dataset keep theirs in one `Normalisers` file, `dataset::NORMALISERS`).
#[derive(Debug, thiserror::Error)]
pub enum NormaliseError {
    /// `fit` got no rows.
    #[error("cannot fit a quantile normaliser on empty data")]
    EmptyData,
    /// `fit` got a dimension of 0.
    #[error("cannot fit a quantile normaliser with 0 features per row")]
    ZeroDimension,
    /// The length of the row-major data given to `fit` is not a multiple of the dimension.
    #[error("data length {len} is not a multiple of the dimension {dim}")]
    RaggedData {
        /// Length of the data, in values.
        len: usize,
        /// Number of features per row.
        dim: usize,
    },
    /// The data given to `fit` holds a NaN or an infinity.
    #[error("non-finite value {value} at row {row}, feature {feature}")]
    NonFinite {
        /// Row of the first non-finite value (0-based).
        row: usize,
        /// Feature of the first non-finite value (0-based).
        feature: usize,
        /// The value itself.
        value: f32,
    },
    /// The quantile count asked of `fit` is outside `2..=MAX_QUANTILES`.
    #[error(
        "bad quantile count {requested}: it must be between 2 and {}",
        QuantileNormaliser::MAX_QUANTILES
    )]
    BadQuantileCount {
        /// The count that was asked for.
        requested: usize,
    },
    /// The text is not JSON of the normaliser's shape.
    #[error("cannot parse quantile normaliser from {path}: {message}")]
    Parse {
        /// Where the text came from (a path, or a description given by the caller).
        path: String,
        /// What the JSON parser said.
        message: String,
    },
    /// The JSON has the right shape but its content is invalid.
    #[error("corrupt quantile normaliser in {path}: {reason}")]
    Corrupt {
        /// Where the text came from (a path, or a description given by the caller).
        path: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Checks a parsed file and turns it into a normaliser; errors name `source`.
fn validate(file: NormaliserFile, source: &str) -> Result<QuantileNormaliser, NormaliseError> {
    let corrupt = |reason: String| NormaliseError::Corrupt {
        path: source.to_owned(),
        reason,
    };
    if file.version != FORMAT_VERSION {
        return Err(corrupt(format!(
            "format version {} is not the supported version {FORMAT_VERSION}",
            file.version
        )));
    }
    if file.quantiles.is_empty() {
        return Err(corrupt("it has no features".to_owned()));
    }
    for (j, q) in file.quantiles.iter().enumerate() {
        if q.len() < 2 || q.len() > QuantileNormaliser::MAX_QUANTILES {
            return Err(corrupt(format!(
                "feature {j} has {} quantiles, not between 2 and {}",
                q.len(),
                QuantileNormaliser::MAX_QUANTILES
            )));
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(corrupt(format!(
                "quantile {i} of feature {j} is not finite ({})",
                q[i]
            )));
        }
        if let Some(i) = q.windows(2).position(|w| w[1] < w[0]) {
            return Err(corrupt(format!(
                "quantiles of feature {j} are not sorted: quantile {} ({}) is below quantile {i} ({})",
                i + 1,
                q[i + 1],
                q[i]
            )));
        }
    }
    Ok(QuantileNormaliser {
        version: file.version,
        quantiles: file.quantiles,
    })
}

/// The `h`-th order statistic of `sorted` with linear interpolation, `h` in `[0, len - 1]`.
///
/// Uses numpy's two-sided lerp so that whole `h` give the order statistic exactly.
fn interpolated_order_statistic(sorted: &[f32], h: f64) -> f64 {
    let last = sorted.len() - 1;
    let lo = (h.floor() as usize).min(last);
    let hi = (lo + 1).min(last);
    let t = h - lo as f64;
    let a = f64::from(sorted[lo]);
    let b = f64::from(sorted[hi]);
    let d = b - a;
    if t < 0.5 {
        a + d * t
    } else {
        b - d * (1.0 - t)
    }
}

impl QuantileNormaliser {
    /// The largest number of quantiles kept per feature (and the usual choice).
    pub const MAX_QUANTILES: usize = 1000;

    /// Fits the normaliser on `data`, row-major, `rows × dim`.
    ///
    /// Each feature keeps `min(max_quantiles, max(rows, 2))` quantiles (a single row gives a
    /// constant feature).
    ///
    /// # Errors
    ///
    /// [`NormaliseError::BadQuantileCount`] if `max_quantiles` is not in
    /// `2..=MAX_QUANTILES`, [`NormaliseError::ZeroDimension`] if `dim` is 0,
    /// [`NormaliseError::EmptyData`] if `data` is empty, [`NormaliseError::RaggedData`] if its
    /// length is not a multiple of `dim`, [`NormaliseError::NonFinite`] (naming the first row and
    /// feature) if it holds a NaN or an infinity.
    pub fn fit(data: &[f32], dim: usize, max_quantiles: usize) -> Result<Self, NormaliseError> {
        if !(2..=Self::MAX_QUANTILES).contains(&max_quantiles) {
            return Err(NormaliseError::BadQuantileCount {
                requested: max_quantiles,
            });
        }
        if dim == 0 {
            return Err(NormaliseError::ZeroDimension);
        }
        if data.is_empty() {
            return Err(NormaliseError::EmptyData);
        }
        if !data.chunks_exact(dim).remainder().is_empty() {
            return Err(NormaliseError::RaggedData {
                len: data.len(),
                dim,
            });
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(NormaliseError::NonFinite {
                row: i / dim,
                feature: i % dim,
                value: data[i],
            });
        }
        let rows = data.len() / dim;
        let n = max_quantiles.min(rows.max(2));
        let mut column = Vec::with_capacity(rows);
        let quantiles = (0..dim)
            .map(|j| {
                column.clear();
                column.extend(data.iter().skip(j).step_by(dim).copied());
                column.sort_unstable_by(f32::total_cmp);
                let (min, max) = (column[0], column[rows - 1]);
                let scale = (rows - 1) as f64 / (n - 1) as f64;
                let mut previous = min;
                (0..n)
                    .map(|i| {
                        let h = if i == n - 1 {
                            (rows - 1) as f64
                        } else {
                            i as f64 * scale
                        };
                        let q = interpolated_order_statistic(&column, h) as f32;
                        // Guard against rounding: keep the quantiles sorted and in range.
                        previous = q.clamp(previous, max);
                        previous
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            version: FORMAT_VERSION,
            quantiles,
        })
    }

    /// Number of features per row.
    pub fn dim(&self) -> usize {
        self.quantiles.len()
    }

    /// The quantiles of `feature`, non-decreasing, at least 2.
    ///
    /// # Panics
    ///
    /// If `feature >= self.dim()`.
    pub fn quantiles(&self, feature: usize) -> &[f32] {
        &self.quantiles[feature]
    }

    /// Transforms one row of length [`dim`](Self::dim) in place (see
    /// [`transform_value`](Self::transform_value)).
    ///
    /// # Panics
    ///
    /// If `row.len() != self.dim()`.
    pub fn transform(&self, row: &mut [f32]) {
        assert_eq!(
            row.len(),
            self.dim(),
            "row length does not match the normaliser's dimension"
        );
        for (j, x) in row.iter_mut().enumerate() {
            *x = self.transform_value(j, *x);
        }
    }

    /// Maps one normalised row of length [`dim`](Self::dim) back in place (see
    /// [`inverse_value`](Self::inverse_value)).
    ///
    /// # Panics
    ///
    /// If `row.len() != self.dim()`.
    pub fn inverse(&self, row: &mut [f32]) {
        assert_eq!(
            row.len(),
            self.dim(),
            "row length does not match the normaliser's dimension"
        );
        for (j, u) in row.iter_mut().enumerate() {
            *u = self.inverse_value(j, *u);
        }
    }

    /// Transforms many rows in place, row-major.
    ///
    /// # Panics
    ///
    /// If `data.len()` is not a multiple of [`dim`](Self::dim).
    pub fn transform_rows(&self, data: &mut [f32]) {
        assert!(
            data.chunks_exact(self.dim()).remainder().is_empty(),
            "data length is not a multiple of the normaliser's dimension"
        );
        for row in data.chunks_exact_mut(self.dim()) {
            self.transform(row);
        }
    }

    /// Maps many normalised rows back in place, row-major.
    ///
    /// # Panics
    ///
    /// If `data.len()` is not a multiple of [`dim`](Self::dim).
    pub fn inverse_rows(&self, data: &mut [f32]) {
        assert!(
            data.chunks_exact(self.dim()).remainder().is_empty(),
            "data length is not a multiple of the normaliser's dimension"
        );
        for row in data.chunks_exact_mut(self.dim()) {
            self.inverse(row);
        }
    }

    /// Transforms one value `x` of feature `j` to [0, 1]; the batch functions use it.
    ///
    /// Below the first quantile gives 0, above the last gives 1, a value equal to a run of tied
    /// quantiles gives the middle of their references (0.5 for a constant feature at its
    /// constant), anything else is interpolated linearly. Non-decreasing in `x`. NaN gives NaN.
    ///
    /// # Panics
    ///
    /// If `j >= self.dim()`.
    pub fn transform_value(&self, j: usize, x: f32) -> f32 {
        let q = self.quantiles[j].as_slice();
        if x.is_nan() {
            return f32::NAN;
        }
        let last = q.len() - 1;
        // Number of quantiles ≤ x; the last of them is q[k].
        let count = q.partition_point(|&v| v <= x);
        if count == 0 {
            return 0.0;
        }
        let k = count - 1;
        let pos = if q[k] < x {
            if k == last {
                return 1.0;
            }
            // q[k] < x < q[k + 1]: interpolate in index space so that the result stays
            // monotone across knots.
            let lo = f64::from(q[k]);
            let t = (f64::from(x) - lo) / (f64::from(q[k + 1]) - lo);
            k as f64 + t.min(1.0)
        } else {
            // x == q[m] == … == q[k]: the middle of the run.
            let m = q[..k].partition_point(|&v| v < x);
            0.5 * (m + k) as f64
        };
        (pos / last as f64) as f32
    }

    /// Maps one normalised value `u` of feature `j` back: `u` is clipped to [0, 1] and
    /// interpolated linearly over the quantiles (a constant feature gives its constant).
    /// Non-decreasing in `u`. NaN gives NaN.
    ///
    /// # Panics
    ///
    /// If `j >= self.dim()`.
    pub fn inverse_value(&self, j: usize, u: f32) -> f32 {
        let q = self.quantiles[j].as_slice();
        if u.is_nan() {
            return f32::NAN;
        }
        let last = q.len() - 1;
        let pos = f64::from(u.clamp(0.0, 1.0)) * last as f64;
        if pos >= last as f64 {
            return q[last];
        }
        // pos ≥ 0, so truncating is flooring: the conversion is one instruction, where
        // `floor` is a libm call on the SSE2 baseline this crate is built for.
        let k = pos as usize;
        let t = pos - k as f64;
        let (a, b) = (f64::from(q[k]), f64::from(q[k + 1]));
        (a + t * (b - a)).clamp(a, b) as f32
    }

    /// The normaliser as JSON, `{"version":1,"quantiles":[[…],…]}`.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a quantile normaliser always serialises to JSON")
    }

    /// Reads a normaliser from JSON written by [`to_json`](Self::to_json); `source` names
    /// where the text came from, for the error messages.
    ///
    /// Every feature must have between 2 and [`MAX_QUANTILES`](Self::MAX_QUANTILES) finite,
    /// non-decreasing quantiles, and there must be at least one feature. The features need not
    /// all have the same number of quantiles (`fit` always gives them the same).
    ///
    /// # Errors
    ///
    /// [`NormaliseError::Parse`] if the text is not JSON of the right shape (unknown fields
    /// included), [`NormaliseError::Corrupt`] if the version is not the supported one or the
    /// quantiles break the rules above; both name `source`.
    pub fn from_json(text: &str, source: &str) -> Result<Self, NormaliseError> {
        let file: NormaliserFile =
            serde_json::from_str(text).map_err(|e| NormaliseError::Parse {
                path: source.to_owned(),
                message: e.to_string(),
            })?;
        validate(file, source)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A tiny deterministic generator (splitmix64), so the tests need no `rand`.
    struct SplitMix(u64);

    impl SplitMix {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }

        /// Uniform on [0, 1).
        fn uniform(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
        }

        /// Exponential with rate 1.
        fn exponential(&mut self) -> f64 {
            -(1.0 - self.uniform()).ln()
        }
    }

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    /// A data set for the property tests: `dim` features, `rows` rows, values in ±1000, and,
    /// when `grid` is set, rounded to a coarse grid so that ties are common.
    fn data_set() -> impl Strategy<Value = (Vec<f32>, usize, usize)> {
        (1usize..4, 100usize..400, 2usize..=1000, any::<bool>()).prop_flat_map(
            |(dim, rows, max_q, grid)| {
                prop::collection::vec(-1000.0f32..1000.0, dim * rows).prop_map(move |mut data| {
                    if grid {
                        for v in &mut data {
                            *v = (*v / 100.0).round() * 100.0;
                        }
                    }
                    (data, dim, max_q)
                })
            },
        )
    }

    fn feature_range(data: &[f32], dim: usize, j: usize) -> (f32, f32) {
        data.iter()
            .skip(j)
            .step_by(dim)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// inverse(transform(x)) ≈ x for x in [min, max] of each feature.
        ///
        /// Tolerance: `u` is rounded to f32 (relative error 2^-24), which moves the position in
        /// index space by at most (n − 1)·2^-24 < 6e-5, and so x by at most 6e-5 times the gap
        /// between two quantiles, itself at most the range; the f32 result adds half an ulp of
        /// the value. Hence 1e-4·range + 2·EPSILON·max|x|.
        #[test]
        fn round_trip_inside_range(
            (data, dim, max_q) in data_set(),
            fractions in prop::collection::vec(0.0f32..=1.0, 1..50),
        ) {
            let norm = QuantileNormaliser::fit(&data, dim, max_q).unwrap();
            prop_assert_eq!(norm.dim(), dim);
            for j in 0..dim {
                let (lo, hi) = feature_range(&data, dim, j);
                let range = hi - lo;
                let tol = 1e-4 * range + 2.0 * f32::EPSILON * lo.abs().max(hi.abs());
                let queries = fractions
                    .iter()
                    .map(|f| (lo + f * range).clamp(lo, hi))
                    .chain(norm.quantiles(j).iter().copied())
                    .chain(data.iter().skip(j).step_by(dim).copied());
                for x in queries {
                    let u = norm.transform_value(j, x);
                    prop_assert!((0.0..=1.0).contains(&u), "u = {} for x = {}", u, x);
                    let back = norm.inverse_value(j, u);
                    prop_assert!(
                        close(back, x, tol),
                        "feature {}: x = {}, u = {}, back = {}, tol = {}", j, x, u, back, tol
                    );
                }
            }
        }

        /// x1 ≤ x2 ⇒ transform(x1) ≤ transform(x2), inside and outside the range and on ties;
        /// and the inverse is monotone too.
        #[test]
        fn monotone(
            (data, dim, max_q) in data_set(),
            queries in prop::collection::vec(-3000.0f32..3000.0, 1..100),
            picks in prop::collection::vec(any::<prop::sample::Index>(), 1..50),
            mut us in prop::collection::vec(-0.5f32..1.5, 1..100),
        ) {
            let norm = QuantileNormaliser::fit(&data, dim, max_q).unwrap();
            for j in 0..dim {
                let mut xs = queries.clone();
                // Exact data values (tied regions when the data is on a grid) and their
                // neighbours.
                for p in &picks {
                    let v = data[p.index(data.len() / dim) * dim + j];
                    let eps = 1e-4 * (1.0 + v.abs());
                    xs.extend([v, v - eps, v + eps]);
                }
                xs.extend(norm.quantiles(j).iter().copied());
                xs.extend([f32::NEG_INFINITY, f32::INFINITY, f32::MIN, f32::MAX]);
                xs.sort_by(f32::total_cmp);
                let ts: Vec<f32> = xs.iter().map(|&x| norm.transform_value(j, x)).collect();
                for (w, x) in ts.windows(2).zip(xs.windows(2)) {
                    prop_assert!(
                        w[0] <= w[1],
                        "feature {}: transform({}) = {} > transform({}) = {}", j, x[0], w[0], x[1], w[1]
                    );
                }
                us.sort_by(f32::total_cmp);
                let inv: Vec<f32> = us.iter().map(|&u| norm.inverse_value(j, u)).collect();
                for w in inv.windows(2) {
                    prop_assert!(w[0] <= w[1], "inverse not monotone: {} > {}", w[0], w[1]);
                }
            }
        }

        /// The batch functions agree with the per-value ones, feature by feature.
        #[test]
        fn rows_match_values((data, dim, max_q) in data_set()) {
            let norm = QuantileNormaliser::fit(&data, dim, max_q).unwrap();
            let mut rows = data.clone();
            norm.transform_rows(&mut rows);
            for (i, (&u, &x)) in rows.iter().zip(&data).enumerate() {
                prop_assert_eq!(u.to_bits(), norm.transform_value(i % dim, x).to_bits());
            }
            let transformed = rows.clone();
            norm.inverse_rows(&mut rows);
            for (i, (&x, &u)) in rows.iter().zip(&transformed).enumerate() {
                prop_assert_eq!(x.to_bits(), norm.inverse_value(i % dim, u).to_bits());
            }
        }
    }

    /// 5000 rows of two skewed features (exponential, and its cube) map to ≈ uniform.
    #[test]
    fn training_data_maps_to_uniform() {
        let mut rng = SplitMix(42);
        let rows = 5000;
        let data: Vec<f32> = (0..rows)
            .flat_map(|_| {
                let e = rng.exponential();
                [e as f32, (3.0 * rng.exponential()).powi(3) as f32]
            })
            .collect();
        let norm = QuantileNormaliser::fit(&data, 2, QuantileNormaliser::MAX_QUANTILES).unwrap();
        assert_eq!(norm.quantiles(0).len(), 1000);
        let mut out = data.clone();
        norm.transform_rows(&mut out);
        for j in 0..2 {
            let mut u: Vec<f32> = out.iter().skip(j).step_by(2).copied().collect();
            let mean = u.iter().map(|&v| f64::from(v)).sum::<f64>() / rows as f64;
            assert!((mean - 0.5).abs() < 0.01, "feature {j}: mean {mean}");
            u.sort_by(f32::total_cmp);
            let n = rows as f64;
            let ks = u
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    let v = f64::from(v);
                    (i as f64 / n - v).abs().max(((i + 1) as f64 / n - v).abs())
                })
                .fold(0.0, f64::max);
            assert!(ks < 0.02, "feature {j}: max |ECDF - identity| = {ks}");
        }
        // The raw data is far from uniform on [0, 1], so the check above can fail.
        let raw_mean = data.iter().step_by(2).map(|&v| f64::from(v)).sum::<f64>() / rows as f64;
        assert!((raw_mean - 1.0).abs() < 0.1);
    }

    /// 7 rows give 7 quantiles, the sorted data itself, and still round-trip.
    #[test]
    fn fewer_rows_than_quantiles() {
        let data = [5.0f32, -1.0, 3.5, 10.0, 0.25, 7.0, 2.0];
        let norm = QuantileNormaliser::fit(&data, 1, 1000).unwrap();
        let mut sorted = data.to_vec();
        sorted.sort_by(f32::total_cmp);
        assert_eq!(norm.quantiles(0), sorted.as_slice());
        for (i, &q) in sorted.iter().enumerate() {
            let u = norm.transform_value(0, q);
            assert!(close(u, i as f32 / 6.0, 1e-6), "u({q}) = {u}");
            assert!(close(norm.inverse_value(0, u), q, 1e-5));
        }
        for w in sorted.windows(2) {
            let mid = 0.5 * (w[0] + w[1]);
            let back = norm.inverse_value(0, norm.transform_value(0, mid));
            assert!(close(back, mid, 1e-5), "{mid} -> {back}");
        }
        // A single row is a constant feature with 2 quantiles.
        let one = QuantileNormaliser::fit(&[4.0, 9.0], 2, 1000).unwrap();
        assert_eq!(one.quantiles(0), &[4.0, 4.0]);
        assert_eq!(one.quantiles(1), &[9.0, 9.0]);
    }

    /// A constant feature: 0.5 at the constant, 0 below, 1 above; the inverse is the constant.
    #[test]
    fn constant_feature() {
        let data: Vec<f32> = (0..50).flat_map(|i| [3.0, i as f32]).collect();
        let norm = QuantileNormaliser::fit(&data, 2, 100).unwrap();
        assert!(norm.quantiles(0).iter().all(|&q| q == 3.0));
        assert_eq!(norm.transform_value(0, 3.0), 0.5);
        assert_eq!(norm.transform_value(0, 2.9), 0.0);
        assert_eq!(norm.transform_value(0, 3.1), 1.0);
        assert_eq!(norm.transform_value(0, f32::NEG_INFINITY), 0.0);
        assert_eq!(norm.transform_value(0, f32::INFINITY), 1.0);
        for u in [-1.0, 0.0, 0.3, 0.5, 1.0, 2.0] {
            assert_eq!(norm.inverse_value(0, u), 3.0);
        }
        let mut rows = data.clone();
        norm.transform_rows(&mut rows);
        assert!(rows.iter().all(|v| v.is_finite()));
        assert!(rows.iter().step_by(2).all(|&v| v == 0.5));
        norm.inverse_rows(&mut rows);
        assert!(rows.iter().all(|v| v.is_finite()));
        assert!(rows.iter().step_by(2).all(|&v| v == 3.0));
    }

    /// Values outside the fitted range clip to 0 and 1; 0 and 1 invert to min and max.
    #[test]
    fn outside_range_clips() {
        let data: Vec<f32> = (0..=100).map(|i| i as f32 * 0.5 - 10.0).collect();
        let norm = QuantileNormaliser::fit(&data, 1, 1000).unwrap();
        for x in [-10.5, -1e9, f32::MIN, f32::NEG_INFINITY] {
            assert_eq!(norm.transform_value(0, x), 0.0, "x = {x}");
        }
        for x in [40.01, 1e9, f32::MAX, f32::INFINITY] {
            assert_eq!(norm.transform_value(0, x), 1.0, "x = {x}");
        }
        assert_eq!(norm.transform_value(0, -10.0), 0.0);
        assert_eq!(norm.transform_value(0, 40.0), 1.0);
        for u in [0.0, -0.1, -1e9, f32::NEG_INFINITY] {
            assert_eq!(norm.inverse_value(0, u), -10.0, "u = {u}");
        }
        for u in [1.0, 1.1, 1e9, f32::INFINITY] {
            assert_eq!(norm.inverse_value(0, u), 40.0, "u = {u}");
        }
    }

    /// NaN passes through as NaN, in both directions.
    #[test]
    fn nan_maps_to_nan() {
        let norm = QuantileNormaliser::fit(&[0.0, 1.0, 2.0], 1, 10).unwrap();
        assert!(norm.transform_value(0, f32::NAN).is_nan());
        assert!(norm.inverse_value(0, f32::NAN).is_nan());
    }

    /// A feature taking only 0 and 1, half each: each value maps to the middle of its run.
    #[test]
    fn ties_map_to_middle_of_run() {
        for rows in [100usize, 1000, 5000] {
            let data: Vec<f32> = (0..rows).map(|i| (i % 2) as f32).collect();
            let norm = QuantileNormaliser::fit(&data, 1, 1000).unwrap();
            let u0 = norm.transform_value(0, 0.0);
            let u1 = norm.transform_value(0, 1.0);
            assert!(close(u0, 0.25, 0.01), "rows {rows}: u(0) = {u0}");
            assert!(close(u1, 0.75, 0.01), "rows {rows}: u(1) = {u1}");
            let half = norm.transform_value(0, 0.5);
            assert!(
                half.is_finite() && u0 < half && half < u1,
                "u(0.5) = {half}"
            );
            let mut out = data.clone();
            norm.transform_rows(&mut out);
            assert!(out.iter().all(|v| v.is_finite()));
            let mean = out.iter().map(|&v| f64::from(v)).sum::<f64>() / rows as f64;
            assert!((mean - 0.5).abs() < 0.01, "mean {mean}");
            // Inverting the middle of a run gives the run's value back.
            assert_eq!(norm.inverse_value(0, u0), 0.0);
            assert_eq!(norm.inverse_value(0, u1), 1.0);
        }
        // Exactly: 100 rows → 100 quantiles, q_0..q_49 = 0 and q_50..q_99 = 1.
        let data: Vec<f32> = (0..100).map(|i| (i % 2) as f32).collect();
        let norm = QuantileNormaliser::fit(&data, 1, 1000).unwrap();
        assert!(close(norm.transform_value(0, 0.0), 49.0 / 198.0, 1e-6));
        assert!(close(
            norm.transform_value(0, 1.0),
            (50.0 + 99.0) / 198.0,
            1e-6
        ));
    }

    /// Small cases worked by hand (and checked against numpy's `np.percentile`).
    #[test]
    fn known_small_cases() {
        let norm = QuantileNormaliser::fit(&[0.0, 1.0, 2.0, 3.0, 4.0], 1, 5).unwrap();
        assert_eq!(norm.quantiles(0), &[0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(norm.transform_value(0, 2.0), 0.5);
        assert_eq!(norm.transform_value(0, 0.5), 0.125);
        assert_eq!(norm.inverse_value(0, 0.625), 2.5);
        let mut row = [3.5];
        norm.transform(&mut row);
        assert_eq!(row, [0.875]);
        norm.inverse(&mut row);
        assert_eq!(row, [3.5]);
        // np.percentile([1, 2, 4, 8], [0, 50, 100]) == [1, 3, 8].
        let norm = QuantileNormaliser::fit(&[8.0, 1.0, 4.0, 2.0], 1, 3).unwrap();
        assert_eq!(norm.quantiles(0), &[1.0, 3.0, 8.0]);
        // np.percentile(range(10), linspace(0, 100, 4)) == [0, 3, 6, 9];
        // np.percentile(range(11), linspace(0, 100, 4)) == [0, 3.333…, 6.666…, 10].
        let ten: Vec<f32> = (0..10).map(|i| i as f32).collect();
        let norm = QuantileNormaliser::fit(&ten, 1, 4).unwrap();
        assert_eq!(norm.quantiles(0), &[0.0, 3.0, 6.0, 9.0]);
        let eleven: Vec<f32> = (0..11).map(|i| i as f32).collect();
        let norm = QuantileNormaliser::fit(&eleven, 1, 4).unwrap();
        let q = norm.quantiles(0);
        assert_eq!(q[0], 0.0);
        assert!(close(q[1], 10.0 / 3.0, 1e-6) && close(q[2], 20.0 / 3.0, 1e-6));
        assert_eq!(q[3], 10.0);
        // Row-major layout: feature 1 of [[0, 10], [1, 20], [2, 30]].
        let norm = QuantileNormaliser::fit(&[0.0, 10.0, 1.0, 20.0, 2.0, 30.0], 2, 3).unwrap();
        assert_eq!(norm.quantiles(1), &[10.0, 20.0, 30.0]);
        let mut row = [1.0, 25.0];
        norm.transform(&mut row);
        assert_eq!(row, [0.5, 0.75]);
    }

    #[test]
    #[should_panic(expected = "row length")]
    fn transform_rejects_wrong_row_length() {
        let norm = QuantileNormaliser::fit(&[0.0, 1.0, 2.0, 3.0], 2, 2).unwrap();
        norm.transform(&mut [0.0, 1.0, 2.0]);
    }

    #[test]
    fn fit_errors() {
        let err = QuantileNormaliser::fit(&[], 3, 100).unwrap_err();
        assert!(matches!(err, NormaliseError::EmptyData), "{err:?}");
        let err = QuantileNormaliser::fit(&[1.0, 2.0], 0, 100).unwrap_err();
        assert!(matches!(err, NormaliseError::ZeroDimension), "{err:?}");
        let err = QuantileNormaliser::fit(&[1.0; 7], 3, 100).unwrap_err();
        assert!(
            matches!(err, NormaliseError::RaggedData { len: 7, dim: 3 }),
            "{err:?}"
        );
        let mut data = vec![0.5f32; 12];
        data[7] = f32::NAN;
        let err = QuantileNormaliser::fit(&data, 3, 100).unwrap_err();
        assert!(
            matches!(err, NormaliseError::NonFinite { row: 2, feature: 1, value } if value.is_nan()),
            "{err:?}"
        );
        let message = err.to_string();
        assert!(
            message.contains("row 2") && message.contains("feature 1"),
            "{message}"
        );
        data[7] = 0.0;
        data[3] = f32::INFINITY;
        let err = QuantileNormaliser::fit(&data, 3, 100).unwrap_err();
        assert!(
            matches!(
                err,
                NormaliseError::NonFinite {
                    row: 1,
                    feature: 0,
                    ..
                }
            ),
            "{err:?}"
        );
        data[3] = 0.0;
        for requested in [0, 1, 1001, usize::MAX] {
            let err = QuantileNormaliser::fit(&data, 3, requested).unwrap_err();
            assert!(
                matches!(err, NormaliseError::BadQuantileCount { requested: r } if r == requested),
                "{err:?}"
            );
        }
        for ok in [2, 3, 1000] {
            assert!(QuantileNormaliser::fit(&data, 3, ok).is_ok());
        }
    }

    #[test]
    fn json_round_trip_and_errors() {
        let norm = QuantileNormaliser::fit(&[0.1, 5.0, 0.2, 7.0, 0.3, 6.0], 2, 3).unwrap();
        let json = norm.to_json();
        assert_eq!(
            QuantileNormaliser::from_json(&json, "memory").unwrap(),
            norm
        );
        // serde by another route validates too.
        let via_serde: QuantileNormaliser = serde_json::from_str(&json).unwrap();
        assert_eq!(via_serde, norm);

        let cases = [
            ("not json", true),
            (r#"{"version":1}"#, true),
            (r#"{"version":1,"quantiles":[[0,1]],"extra":3}"#, true),
            (r#"{"version":1,"quantiles":[["a","b"]]}"#, true),
            (r#"{"version":1,"quantiles":[[0,null]]}"#, true),
            (r#"[1,2,3]"#, true),
            (r#"{"version":2,"quantiles":[[0,1]]}"#, false),
            (r#"{"version":1,"quantiles":[]}"#, false),
            (r#"{"version":1,"quantiles":[[0,1],[3]]}"#, false),
            (r#"{"version":1,"quantiles":[[0,1],[]]}"#, false),
            (r#"{"version":1,"quantiles":[[0,2,1]]}"#, false),
            // Beyond f32: the exact parser says so (a parse error naming the file).
            (r#"{"version":1,"quantiles":[[0,1e39]]}"#, true),
        ];
        for (text, is_parse) in cases {
            let err = QuantileNormaliser::from_json(text, "model-42.json").unwrap_err();
            match (&err, is_parse) {
                (NormaliseError::Parse { path, .. }, true)
                | (NormaliseError::Corrupt { path, .. }, false) => {
                    assert_eq!(path, "model-42.json");
                }
                _ => panic!("{text}: unexpected {err:?}"),
            }
            assert!(err.to_string().contains("model-42.json"), "{err}");
            assert!(
                serde_json::from_str::<QuantileNormaliser>(text).is_err(),
                "{text}"
            );
        }
        let err = QuantileNormaliser::from_json(r#"{"version":1,"quantiles":[[0,2,1]]}"#, "x")
            .unwrap_err();
        assert!(err.to_string().contains("not sorted"), "{err}");
        let err =
            QuantileNormaliser::from_json(r#"{"version":7,"quantiles":[[0,1]]}"#, "x").unwrap_err();
        assert!(err.to_string().contains("version 7"), "{err}");
        // Tied quantiles are valid.
        let tied =
            QuantileNormaliser::from_json(r#"{"version":1,"quantiles":[[2,2,2]]}"#, "x").unwrap();
        assert_eq!(tied.transform_value(0, 2.0), 0.5);
    }
}
