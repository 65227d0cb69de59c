//! The MPPI configuration: plain data with the study's defaults and a validation.

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::simd::VectorUnit;

/// Where the mean control sequence of a planning step comes from, for the built-in
/// warm starts (a learned one is plugged in with [`crate::Mppi::with_warm_start`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WarmStartKind {
    /// The last plan as it is (the study's code).
    #[default]
    Previous,
    /// The last plan shifted by one step, the last control repeated.
    Shift,
    /// Zeros.
    Zero,
}

/// Savitzky–Golay smoothing of the plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmoothingConfig {
    /// Whether the plan is smoothed (off in the study).
    pub enabled: bool,
    /// Window length in control steps (odd).
    pub window: usize,
    /// Polynomial order (< window).
    pub order: usize,
}

impl Default for SmoothingConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            window: 5,
            order: 3,
        }
    }
}

/// Settings of the MPPI planner. `Default` gives the study's values for navigation;
/// [`MppiConfig::plain`] pytorch_mppi's. Change what you need and let `Mppi::new`
/// check it:
///
/// ```
/// use tmppi::{MppiConfig, WarmStartKind};
///
/// let config = MppiConfig {
///     samples: 1000,
///     horizon: 15,
///     noise_sigma: vec![0.5, 0.2],
///     warm_start: WarmStartKind::Shift,
///     threads: Some(1),
///     ..MppiConfig::default()
/// };
/// assert!(config.validate(2).is_ok());
/// // A bad field is an error that names it.
/// let bad = MppiConfig { temperature: -1.0, ..config };
/// assert!(bad.validate(2).unwrap_err().to_string().contains("temperature"));
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MppiConfig {
    /// K: number of sampled control sequences per iteration.
    pub samples: usize,
    /// H: planning horizon in control steps.
    pub horizon: usize,
    /// λ: temperature of the weights exp(−S/λ) (cost units).
    pub temperature: Real,
    /// σ: standard deviation of the sampling noise, one per control dimension
    /// (control units).
    pub noise_sigma: Vec<Real>,
    /// ρ ∈ [0, 1]: share of the samples that are pure noise around zero instead of
    /// noise around the mean.
    pub exploration: Real,
    /// Where the mean comes from before each step.
    pub warm_start: WarmStartKind,
    /// Add the control-cost (likelihood-ratio) term λ Σ_t U_tᵀ Σ⁻¹ ε_t to every
    /// sample's cost (off in the study).
    pub control_cost: bool,
    /// With `control_cost`, the term takes the noise's magnitude, λ Σ_t U_tᵀ Σ⁻¹ |ε_t|
    /// (pytorch_mppi's `noise_abs_cost`: no sample is favoured for noise that points
    /// against the mean, so that equal costs do not pull the plan towards zero). Off by
    /// default; refused without `control_cost`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub noise_abs_cost: bool,
    /// Make one sample of every iteration the zero plan (clamped to the bounds), without
    /// noise (pytorch_mppi's `sample_null_action`): sample 0, or the sample after the
    /// warm start's mean and candidates when it offers some. Its control-cost term is
    /// that of ε = 0 − U. Off by default.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sample_null_action: bool,
    /// Savitzky–Golay smoothing of the plan (off in the study).
    pub smoothing: SmoothingConfig,
    /// MPPI iterations per control step (each refines the previous one's plan).
    pub iterations: usize,
    /// Samples per parallel work item, at most: with `threads: None` the items are
    /// split in equal halves down to this size, for rayon's threads to steal; on the
    /// planner's own pool each thread takes one run of consecutive items. Results do
    /// not depend on it or on the thread count; it only trades scheduling overhead
    /// against load balance.
    pub chunk_size: usize,
    /// What the `shift` warm start appends after shifting the plan (one control, m
    /// entries; pytorch_mppi's `u_init`). Empty (the default): the last control is
    /// repeated.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub u_init: Vec<Real>,
    /// Threads of the planning step. `Some(1)`: the calling thread alone, no pool;
    /// `Some(t)`: the calling thread and t − 1 helper threads of the planner's own
    /// pool, started once in [`crate::Mppi::new`]; a helper spins about a millisecond
    /// for the next section before it sleeps, so that the steps of a control loop find
    /// it awake (a sleeping one costs a wake-up), and
    /// on Linux runs off the caller's CPU where it has one to spare
    /// ([`crate::Solution::helped_sections`] says whether they took part); `None` (the default): the rayon pool it is called on (all cores, unless the
    /// caller installs another). The plans do not depend on it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threads: Option<usize>,
    /// Keep the states every sample of the last iteration reached, for
    /// [`crate::Mppi::sampled_states`] (K × H × n more memory; off by default).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub record_rollouts: bool,
    /// A cap: the widest vector unit the rollouts may use. The default, `avx512`, means
    /// "the widest the CPU has", so it reads `Avx512` even on a CPU without AVX-512; the
    /// unit the planner really runs on is [`crate::Mppi::vector_unit`] (printed by its
    /// name with `{}`: `avx512`, `avx2` or `baseline`). The plans do not depend on it.
    #[serde(default, skip_serializing_if = "VectorUnit::is_default")]
    pub vector_unit: VectorUnit,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            samples: 500,
            horizon: 20,
            temperature: 1.0,
            noise_sigma: vec![1.0, 1.0],
            exploration: 0.2,
            warm_start: WarmStartKind::Previous,
            control_cost: false,
            noise_abs_cost: false,
            sample_null_action: false,
            smoothing: SmoothingConfig::default(),
            iterations: 1,
            chunk_size: 64,
            u_init: Vec::new(),
            threads: None,
            record_rollouts: false,
            vector_unit: VectorUnit::default(),
        }
    }
}

impl MppiConfig {
    /// Plain MPPI with pytorch_mppi's defaults, for controls with noise standard
    /// deviations `sigma` (one per control; pytorch_mppi's `noise_sigma` is a covariance,
    /// so its diagonal `c` is σ = √c here): K = 100 (`num_samples`), H = 15 (`horizon`),
    /// λ = 1, every sample around the mean, the control-cost term on, the plan shifted
    /// between steps with zeros appended (`u_init`), one iteration, no smoothing. Where
    /// it differs from pytorch_mppi: the noise is drawn from tmppi's own counter-based
    /// streams (`Controller::reset(seed)`), and `reset` starts from a zero plan where
    /// pytorch_mppi draws one from the noise. (`Default` is the TransformerMPPI study's
    /// setting instead.)
    ///
    /// ```
    /// let config = tmppi::MppiConfig::plain(&[0.5]);
    /// assert_eq!((config.samples, config.horizon), (100, 15));
    /// assert_eq!((config.exploration, config.u_init.as_slice()), (0.0, &[0.0][..]));
    /// ```
    pub fn plain(sigma: &[Real]) -> Self {
        Self {
            samples: 100,
            horizon: 15,
            temperature: 1.0,
            noise_sigma: sigma.to_vec(),
            exploration: 0.0,
            warm_start: WarmStartKind::Shift,
            control_cost: true,
            noise_abs_cost: false,
            sample_null_action: false,
            smoothing: SmoothingConfig::default(),
            iterations: 1,
            chunk_size: 64,
            u_init: vec![0.0; sigma.len()],
            threads: None,
            record_rollouts: false,
            vector_unit: VectorUnit::default(),
        }
    }
}

/// Why a configuration or a problem was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A field has a value outside its domain.
    #[error("invalid `{field}`: {reason}")]
    Invalid {
        /// The field at fault, e.g. `noise_sigma[1]`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A field's length does not match the problem.
    #[error("`{field}` has {found} entries but the problem needs {expected}")]
    DimensionMismatch {
        /// The field at fault.
        field: String,
        /// What the problem needs.
        expected: usize,
        /// What was given.
        found: usize,
    },
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

impl MppiConfig {
    /// Checks every field on its own, and against a problem with `control_dim` controls.
    pub fn validate(&self, control_dim: usize) -> Result<(), ConfigError> {
        if self.samples == 0 {
            return Err(invalid("samples", "must be at least 1"));
        }
        if self.horizon == 0 {
            return Err(invalid("horizon", "must be at least 1"));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(invalid(
                "temperature",
                format!("must be finite and > 0, got {}", self.temperature),
            ));
        }
        if self.noise_sigma.len() != control_dim {
            return Err(ConfigError::DimensionMismatch {
                field: "noise_sigma".into(),
                expected: control_dim,
                found: self.noise_sigma.len(),
            });
        }
        for (i, &s) in self.noise_sigma.iter().enumerate() {
            if !(s.is_finite() && s > 0.0) {
                return Err(invalid(
                    format!("noise_sigma[{i}]"),
                    format!("must be finite and > 0, got {s}"),
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.exploration) {
            return Err(invalid(
                "exploration",
                format!("must lie in [0, 1], got {}", self.exploration),
            ));
        }
        if self.noise_abs_cost && !self.control_cost {
            return Err(invalid(
                "noise_abs_cost",
                "changes the control-cost term, so it needs control_cost",
            ));
        }
        if self.iterations == 0 {
            return Err(invalid("iterations", "must be at least 1"));
        }
        if self.chunk_size == 0 {
            return Err(invalid("chunk_size", "must be at least 1"));
        }
        if let Some(t) = self.threads
            && !(1..=1024).contains(&t)
        {
            return Err(invalid("threads", format!("must be 1 to 1024, got {t}")));
        }
        if !self.u_init.is_empty() {
            if self.u_init.len() != control_dim {
                return Err(ConfigError::DimensionMismatch {
                    field: "u_init".into(),
                    expected: control_dim,
                    found: self.u_init.len(),
                });
            }
            if let Some(i) = self.u_init.iter().position(|u| !u.is_finite()) {
                return Err(invalid(format!("u_init[{i}]"), "must be finite"));
            }
        }

        let sg = &self.smoothing;
        if sg.enabled {
            if sg.window < 3 || sg.window.is_multiple_of(2) {
                return Err(invalid(
                    "smoothing.window",
                    format!("must be odd and ≥ 3, got {}", sg.window),
                ));
            }
            if sg.order >= sg.window {
                return Err(invalid(
                    "smoothing.order",
                    format!("must be below the window ({}), got {}", sg.window, sg.order),
                ));
            }
        }
        Ok(())
    }

    /// Number of samples drawn around the mean, ⌊(1 − ρ) K⌋; the rest are pure noise.
    pub fn mean_samples(&self) -> usize {
        // ρ is an f32, so 0.2 is stored as 0.2000000030; a relative slack of 1e-6 (far
        // above f32 rounding, far below one sample) makes ρ = 0.2, K = 500 give 400.
        let k = self.samples as f64;
        ((1.0 - self.exploration as f64) * k * (1.0 + 1e-6)).floor() as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(e: ConfigError) -> String {
        match e {
            ConfigError::Invalid { field, .. } | ConfigError::DimensionMismatch { field, .. } => {
                field
            }
        }
    }

    #[test]
    fn plain_mppi_is_sized_from_sigma_and_its_u_init_is_checked() {
        let plain = MppiConfig::plain(&[0.5]);
        plain.validate(1).unwrap();
        assert_eq!(plain.warm_start, WarmStartKind::Shift);
        assert!(plain.control_cost && plain.exploration == 0.0);
        // pytorch_mppi's defaults: num_samples = 100, horizon = 15.
        assert_eq!((plain.mean_samples(), plain.horizon), (100, 15));
        // Sized for one control: a two-control problem names both fields.
        assert_eq!(field_of(plain.validate(2).unwrap_err()), "noise_sigma");
        let bad = MppiConfig {
            u_init: vec![Real::NAN],
            ..MppiConfig::plain(&[0.5])
        };
        assert_eq!(field_of(bad.validate(1).unwrap_err()), "u_init[0]");
        let short = MppiConfig {
            u_init: vec![0.0],
            ..MppiConfig::default()
        };
        assert_eq!(field_of(short.validate(2).unwrap_err()), "u_init");
    }

    #[test]
    fn errors_work_in_boxed_send_sync_errors() {
        fn boxed(
            e: impl std::error::Error + Send + Sync + 'static,
        ) -> Box<dyn std::error::Error + Send + Sync> {
            Box::new(e)
        }
        let e = boxed(MppiConfig::default().validate(3).unwrap_err());
        assert!(e.to_string().contains("noise_sigma"));
        let e = boxed(crate::StateError::Dimension {
            expected: 3,
            found: 2,
        });
        assert!(e.to_string().contains("3"));
    }

    #[test]
    fn defaults_are_valid_and_the_studys() {
        let c = MppiConfig::default();
        c.validate(2).unwrap();
        assert_eq!(c.temperature, 1.0);
        assert_eq!(c.noise_sigma, vec![1.0, 1.0]);
        assert_eq!(c.exploration, 0.2);
        assert_eq!(c.iterations, 1);
        assert!(!c.control_cost && !c.smoothing.enabled);
        assert_eq!(c.mean_samples(), 400);
    }

    #[test]
    fn each_bad_field_is_named() {
        let cases: Vec<(MppiConfig, &str)> = vec![
            (
                MppiConfig {
                    samples: 0,
                    ..Default::default()
                },
                "samples",
            ),
            (
                MppiConfig {
                    horizon: 0,
                    ..Default::default()
                },
                "horizon",
            ),
            (
                MppiConfig {
                    temperature: 0.0,
                    ..Default::default()
                },
                "temperature",
            ),
            (
                MppiConfig {
                    temperature: -1.0,
                    ..Default::default()
                },
                "temperature",
            ),
            (
                MppiConfig {
                    noise_sigma: vec![1.0, 0.0],
                    ..Default::default()
                },
                "noise_sigma[1]",
            ),
            (
                MppiConfig {
                    noise_sigma: vec![Real::NAN, 1.0],
                    ..Default::default()
                },
                "noise_sigma[0]",
            ),
            (
                MppiConfig {
                    noise_sigma: vec![1.0, Real::INFINITY],
                    ..Default::default()
                },
                "noise_sigma[1]",
            ),
            (
                MppiConfig {
                    noise_sigma: vec![1.0],
                    ..Default::default()
                },
                "noise_sigma",
            ),
            (
                MppiConfig {
                    exploration: 1.5,
                    ..Default::default()
                },
                "exploration",
            ),
            (
                MppiConfig {
                    exploration: Real::NAN,
                    ..Default::default()
                },
                "exploration",
            ),
            (
                MppiConfig {
                    iterations: 0,
                    ..Default::default()
                },
                "iterations",
            ),
            (
                MppiConfig {
                    noise_abs_cost: true,
                    ..Default::default()
                },
                "noise_abs_cost",
            ),
            (
                MppiConfig {
                    smoothing: SmoothingConfig {
                        enabled: true,
                        window: 4,
                        order: 2,
                    },
                    ..Default::default()
                },
                "smoothing.window",
            ),
        ];
        for (config, field) in cases {
            let err = config.validate(2).unwrap_err();
            assert!(err.to_string().contains(field), "{err}");
            assert_eq!(field_of(err), field);
        }
    }

    #[test]
    fn toml_like_json_round_trip_and_unknown_fields_rejected() {
        let c = MppiConfig::default();
        let s = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<MppiConfig>(&s).unwrap(), c);
        let partial: MppiConfig = serde_json::from_str(r#"{"samples": 42}"#).unwrap();
        assert_eq!(partial.samples, 42);
        assert_eq!(partial.horizon, 20);
        let err = serde_json::from_str::<MppiConfig>(r#"{"sampels": 42}"#).unwrap_err();
        assert!(err.to_string().contains("sampels"));
        let ws: MppiConfig = serde_json::from_str(r#"{"warm_start": "shift"}"#).unwrap();
        assert_eq!(ws.warm_start, WarmStartKind::Shift);
    }
}
