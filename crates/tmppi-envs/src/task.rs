//! What a task is: the [`Task`] trait (seeded episodes from options of its own type, a
//! description for the files, a map for pictures) and [`TaskVisitor`], a command's body
//! written once for every task. The tasks implement [`Task`]; the registry
//! ([`crate::registry`]) alone names them.

use crate::episode::Env;
use crate::{EnvError, Real};

/// What a command asks of a task's episodes, as a table of the options given (its
/// flags, a profile's settings, Python's keyword arguments): each task reads it into its
/// own options type ([`Task::Options`]), and refuses what it has no field for, naming it
/// ([`options`]).
pub type TaskOptions = serde_json::Map<String, serde_json::Value>;

/// The options `given` read as task `T`'s own: an option it has no field for is an
/// error naming it and the task; a value of the wrong type one naming the option.
pub fn options<T: Task>(given: &TaskOptions) -> Result<T::Options, EnvError> {
    let fields = serde_json::to_value(T::Options::default()).unwrap_or_default();
    for name in given.keys() {
        if fields.get(name).is_none() {
            refuse(T::NAME, name, true)?;
        }
    }
    serde_json::from_value(serde_json::Value::Object(given.clone())).map_err(|e| {
        EnvError::InvalidConfig {
            field: "options".into(),
            reason: format!("the task `{}`: {e}", T::NAME),
        }
    })
}

/// The options of the settings given (`None`: not given, the task's default), e.g. a
/// command's flags.
pub fn given<const N: usize>(settings: [(&str, Option<serde_json::Value>); N]) -> TaskOptions {
    settings
        .into_iter()
        .filter_map(|(name, value)| Some((name.to_string(), value?)))
        .collect()
}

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

/// What a picture of a task's map needs.
#[derive(Debug, Clone, PartialEq)]
pub struct MapView {
    /// The map (m).
    pub bounds: crate::bounds::Bounds,
    /// The goal and its tolerance, if the task has one.
    pub goal: Option<([Real; 2], Real)>,
    /// The lane's centre-line points (x, y, θ) and half-width, if the task has one.
    pub lane: Option<(Vec<[Real; 3]>, Real)>,
}

/// A task: a factory of seeded episodes.
pub trait Task: Send + Sync + Sized + 'static {
    /// Its episodes.
    type Env: Env;
    /// Its options: every field has a default (the study's task), and a serialised
    /// default names every field ([`options`] refuses the others).
    type Options: serde::Serialize + serde::de::DeserializeOwned + Default;
    /// Its name in the registry and on the command line: the name of each of its
    /// tasks unless [`Task::name`] says otherwise.
    const NAME: &'static str;
    /// Its name in files and messages (a task made at run time names itself).
    fn name(&self) -> &'static str {
        Self::NAME
    }
    /// The task for `options`.
    fn new(options: Self::Options) -> Result<Self, EnvError>;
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
