//! What a task is: the [`Task`] trait (seeded episodes from [`TaskOptions`], a
//! description for the files, a map for pictures) and [`TaskVisitor`], a command's body
//! written once for every task. The tasks implement [`Task`]; the registry
//! ([`crate::registry`]) alone names them.

use std::path::PathBuf;

use crate::episode::Env;
use crate::{EnvError, Real};

/// What a command asks of a task's episodes (its flags, or a profile's settings).
/// Each task uses what applies to it and refuses the rest, naming it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TaskOptions {
    /// How many obstacles move (the first ones placed).
    pub moving_obstacles: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    pub predict_motion: bool,
    /// A track file and its scale (racing).
    pub track: Option<(PathBuf, Real)>,
    /// The heading-error indicator (racing).
    pub heading_indicator: bool,
}

impl TaskOptions {
    /// An error unless `given` is false: `option` does not apply to `task`.
    pub fn refuse(task: &str, option: &str, given: bool) -> Result<(), EnvError> {
        if given {
            return Err(EnvError::InvalidConfig {
                field: option.into(),
                reason: format!("does not apply to the task `{task}`"),
            });
        }
        Ok(())
    }
}

/// What a picture of a task's map needs.
#[derive(Debug, Clone, PartialEq)]
pub struct MapView {
    /// Half the side of the square map (m).
    pub half_size: Real,
    /// The goal and its tolerance, if the task has one.
    pub goal: Option<([Real; 2], Real)>,
    /// The lane's centre-line points (x, y, θ) and half-width, if the task has one.
    pub lane: Option<(Vec<[Real; 3]>, Real)>,
}

/// A task: a factory of seeded episodes.
pub trait Task: Send + Sync + Sized + 'static {
    /// Its episodes.
    type Env: Env;
    /// Its name in the registry, on the command line and in files.
    const NAME: &'static str;
    /// The task for `options`; options that do not apply are errors naming them.
    fn from_options(options: &TaskOptions) -> Result<Self, EnvError>;
    /// The episode of `seed`, with the first `moving_obstacles` obstacles moving.
    fn episode(&self, seed: u64, moving_obstacles: usize) -> Result<Self::Env, EnvError>;
    /// The settings that made the episodes, for the files that record them.
    fn describe(&self) -> serde_json::Value;
    /// The map, for pictures.
    fn map(&self) -> MapView;
}

/// Something done with a task, whatever its type: a command's body.
pub trait TaskVisitor {
    /// What it gives.
    type Output;
    /// Does it with `task`.
    fn visit<T: Task>(self, task: T) -> Self::Output;
}
