//! The task registry: every task, registered once, and how commands reach it.
//!
//! A task is a [`Task`]: it builds its episodes from [`TaskOptions`] (refusing the
//! options that do not apply to it), describes itself for the files that record it,
//! and gives the map a picture needs. [`TaskKind`] lists the registered tasks, and
//! [`TaskKind::visit`] hands a [`TaskVisitor`] the task by its concrete type, so a
//! command is written once, generically, for all tasks. Adding a task is a module with
//! a `Task` and one line in the `registry!` below.
//!
//! ```
//! use tmppi_envs::episode::Env;
//! use tmppi_envs::task::{Task, TaskKind, TaskOptions, TaskVisitor};
//!
//! /// Counts the steps of a task's episode budget.
//! struct Budget;
//! impl TaskVisitor for Budget {
//!     type Output = usize;
//!     fn visit<T: Task>(self, task: T) -> usize {
//!         task.episode(0, 0).map_or(0, |e| e.step_budget())
//!     }
//! }
//! let nav: TaskKind = "nav2d".parse()?;
//! assert_eq!(nav.visit(&TaskOptions::default(), Budget)?, 150);
//! assert!("boat".parse::<TaskKind>().is_err());
//! # Ok::<(), tmppi_envs::EnvError>(())
//! ```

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
pub trait Task: Sync + Sized {
    /// Its episodes.
    type Env: Env + Send;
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

/// Declares the registry: the [`TaskKind`] enum, its names and its dispatch.
macro_rules! registry {
    ($($variant:ident => $task:ty),* $(,)?) => {
        /// A registered task.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum TaskKind {
            $(
                #[doc = concat!("`", stringify!($task), "`.")]
                $variant,
            )*
        }

        impl TaskKind {
            /// Every registered task, in registry order.
            pub const ALL: &'static [TaskKind] = &[$(TaskKind::$variant),*];

            /// Its name.
            pub fn name(self) -> &'static str {
                match self {
                    $(TaskKind::$variant => <$task as Task>::NAME,)*
                }
            }

            /// Builds the task for `options` and hands it to `visitor`.
            pub fn visit<V: TaskVisitor>(
                self,
                options: &TaskOptions,
                visitor: V,
            ) -> Result<V::Output, EnvError> {
                match self {
                    $(TaskKind::$variant => Ok(visitor.visit(<$task>::from_options(options)?)),)*
                }
            }
        }
    };
}

registry! {
    Nav2d => crate::nav2d::NavTask,
    Racing => crate::racing::RacingTask,
    Point => crate::point::PointTask,
}

impl std::str::FromStr for TaskKind {
    type Err = EnvError;

    fn from_str(name: &str) -> Result<Self, EnvError> {
        TaskKind::ALL
            .iter()
            .copied()
            .find(|t| t.name() == name)
            .ok_or_else(|| EnvError::InvalidConfig {
                field: "task".into(),
                reason: format!(
                    "`{name}` is not a task ({})",
                    TaskKind::ALL
                        .iter()
                        .map(|t| t.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })
    }
}

impl std::fmt::Display for TaskKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl serde::Serialize for TaskKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_is_found_by_its_name_and_refuses_what_does_not_apply() {
        for &task in TaskKind::ALL {
            assert_eq!(task.name().parse::<TaskKind>().unwrap(), task);
        }
        let err = "boat".parse::<TaskKind>().unwrap_err().to_string();
        assert!(err.contains("`boat` is not a task (nav2d, racing"), "{err}");
        let track = TaskOptions {
            track: Some(("t.csv".into(), 1.0)),
            ..TaskOptions::default()
        };
        struct Nothing;
        impl TaskVisitor for Nothing {
            type Output = ();
            fn visit<T: Task>(self, _task: T) {}
        }
        let err = TaskKind::Nav2d
            .visit(&track, Nothing)
            .unwrap_err()
            .to_string();
        assert!(err.contains("`track`") && err.contains("nav2d"), "{err}");
    }
}
