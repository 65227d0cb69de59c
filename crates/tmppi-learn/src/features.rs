//! What the learned warm start sees of a task: its feature vector, in one of two
//! layouts. The tasks write the vectors ([`Env::features`],
//! [`Env::robot_frame_features`]); the layout is the learning's choice, recorded in a
//! dataset and a model's card.

use tmppi::Real;
use tmppi_envs::EnvError;
use tmppi_envs::episode::Env;

/// Which feature vector the learned warm start sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureLayout {
    /// The study's: [state ‖ context] in absolute coordinates, obstacles in generation
    /// order ([`Env::features`]); `study` on disk.
    #[default]
    #[serde(rename = "study")]
    Absolute,
    /// In the robot's frame: the goal or the lane ahead, and the nearest obstacles
    /// sorted by distance ([`Env::robot_frame_features`]), which do not depend on where
    /// on the map the robot is or in which order the obstacles were placed.
    RobotFrame,
}

impl FeatureLayout {
    /// Whether this is the study's absolute layout (for `skip_serializing_if`).
    pub fn is_absolute(&self) -> bool {
        *self == FeatureLayout::Absolute
    }

    /// The length of `env`'s feature vector in this layout; an error if the task has
    /// no such layout.
    pub fn dim<E: Env>(self, env: &E) -> Result<usize, EnvError> {
        match self {
            FeatureLayout::Absolute => Ok(env.feature_dim()),
            FeatureLayout::RobotFrame => {
                env.robot_frame_feature_dim()
                    .ok_or_else(|| EnvError::InvalidConfig {
                        field: "features".into(),
                        reason: format!("the task `{}` has no robot-frame layout", env.name()),
                    })
            }
        }
    }

    /// Writes `env`'s feature vector in this layout (of length [`FeatureLayout::dim`]).
    pub fn write<E: Env>(self, env: &E, out: &mut [Real]) {
        match self {
            FeatureLayout::Absolute => env.features(out),
            FeatureLayout::RobotFrame => env.robot_frame_features(out),
        }
    }
}
