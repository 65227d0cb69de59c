//! Experiment profiles: the study's `quick` and `paper` settings as data.
//!
//! The built-in profiles are the TOML files in `experiments/`, compiled in; a user's own
//! TOML file in the same shape works too.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::LearnError;
use crate::eval::EvalSettings;
use crate::train::TrainSettings;

/// Settings of data collection for one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollectSettings {
    /// Number of training maps (episodes), each with its own seed.
    pub maps: usize,
    /// K, MPPI samples per planning step while collecting.
    pub samples: usize,
    /// Maps per dataset shard: a killed collection loses at most one shard.
    pub maps_per_shard: usize,
}

impl Default for CollectSettings {
    fn default() -> Self {
        Self {
            maps: 40,
            samples: 300,
            maps_per_shard: 4,
        }
    }
}

impl CollectSettings {
    /// Checks the fields.
    pub fn validate(&self) -> Result<(), LearnError> {
        let bad = |field: &str, reason: &str| {
            Err(LearnError::InvalidConfig {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if self.maps == 0 {
            return bad("collect.maps", "must be at least 1");
        }
        if self.samples == 0 {
            return bad("collect.samples", "must be at least 1");
        }
        if self.maps_per_shard == 0 {
            return bad("collect.maps_per_shard", "must be at least 1");
        }
        Ok(())
    }
}

/// A profile's settings for one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TaskProfile {
    /// Data collection.
    pub collect: CollectSettings,
    /// The model and its training.
    pub train: TrainSettings,
    /// The evaluation.
    pub eval: EvalSettings,
}

/// An experiment profile: settings per task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Profile {
    /// The profile's name.
    pub name: String,
    /// Navigation.
    pub nav2d: TaskProfile,
    /// Racing.
    pub racing: TaskProfile,
}

/// The built-in profiles, by name.
const BUILT_IN: [(&str, &str); 2] = [
    ("quick", include_str!("../../../experiments/quick.toml")),
    ("paper", include_str!("../../../experiments/paper.toml")),
];

impl Profile {
    /// A built-in profile (`quick`, `paper`) or a TOML file.
    pub fn resolve(name_or_path: &str) -> Result<Self, LearnError> {
        if let Some((name, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::parse(text, &format!("the built-in profile `{name}`"));
        }
        let path = Path::new(name_or_path);
        if !path.exists() {
            return Err(LearnError::InvalidConfig {
                field: "profile".into(),
                reason: format!(
                    "`{name_or_path}` is neither a built-in profile ({}) nor a file",
                    BUILT_IN.map(|b| b.0).join(", ")
                ),
            });
        }
        let text = std::fs::read_to_string(path).map_err(|e| LearnError::io(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and validates a profile; `source` names it in errors.
    pub fn parse(text: &str, source: &str) -> Result<Self, LearnError> {
        let profile: Profile = toml::from_str(text).map_err(|e| LearnError::Parse {
            source_name: source.into(),
            message: e.to_string(),
        })?;
        for task in [&profile.nav2d, &profile.racing] {
            task.collect.validate()?;
            task.train.validate()?;
            task.eval.validate()?;
        }
        Ok(profile)
    }

    /// The settings of task `task` (`nav2d` or `racing`).
    pub fn task(&self, task: &str) -> &TaskProfile {
        if task == "racing" {
            &self.racing
        } else {
            &self.nav2d
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_profiles_have_the_studys_values() {
        let quick = Profile::resolve("quick").unwrap();
        assert_eq!(quick.nav2d.collect.maps, 40);
        assert_eq!(quick.nav2d.collect.samples, 300);
        assert_eq!(quick.racing.collect.maps, 30);
        assert_eq!(quick.racing.collect.samples, 2500);
        let paper = Profile::resolve("paper").unwrap();
        assert_eq!(paper.nav2d.collect.maps, 1000);
        assert_eq!(paper.nav2d.collect.samples, 1000);
        assert_eq!(paper.racing.collect.maps, 300);
        assert_eq!(paper.racing.collect.samples, 10_000);
        let (q, p) = (&quick.nav2d.train, &paper.nav2d.train);
        assert_eq!(
            (q.d_model, q.encoder_layers, q.decoder_layers, q.batch_size),
            (128, 2, 2, 128)
        );
        assert_eq!((q.epochs, q.patience), (80, 15));
        assert_eq!(quick.racing.train.batch_size, 64);
        assert_eq!(
            (p.d_model, p.heads, p.encoder_layers, p.decoder_layers),
            (256, 8, 3, 3)
        );
        assert_eq!(
            (p.feed_forward, p.batch_size, p.epochs, p.patience),
            (512, 256, 2000, 50)
        );
        assert_eq!((p.dropout, p.learning_rate), (0.1, 5e-4));
        assert_eq!(quick.nav2d.eval.samples, vec![50, 100, 200, 300, 400, 500]);
        assert_eq!(quick.nav2d.eval.moving_obstacles, vec![0, 3, 6, 9, 12, 15]);
        assert_eq!(
            paper.racing.eval.samples,
            vec![5000, 6000, 7000, 8000, 9000, 10000]
        );
        assert_eq!(
            paper.racing.eval.moving_obstacles,
            vec![0, 10, 20, 30, 40, 50]
        );
        assert_eq!(paper.racing.eval.episodes, 10);
    }

    #[test]
    fn bad_profiles_are_named() {
        let err = Profile::resolve("quik").unwrap_err();
        assert!(err.to_string().contains("quik"), "{err}");
        let err = Profile::parse("[nav2d.collect]\nmaps = 0\n", "mine.toml").unwrap_err();
        assert!(err.to_string().contains("collect.maps"), "{err}");
        let err = Profile::parse("[nav2d.collect]\nmapz = 3\n", "mine.toml").unwrap_err();
        assert!(
            err.to_string().contains("mine.toml") && err.to_string().contains("mapz"),
            "{err}"
        );
    }
}
