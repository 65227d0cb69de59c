//! The task registry: every task, registered once, and how commands reach it.
//!
//! [`TaskKind`] lists the registered tasks, and [`TaskKind::visit`] hands a
//! [`TaskVisitor`] the task by its concrete type, so a command is written once,
//! generically, for all tasks. Adding a task is a module with a [`Task`] and one line in
//! the `registry!` below.
//!
//! ```
//! use tmppi_envs::episode::Env;
//! use tmppi_envs::registry::TaskKind;
//! use tmppi_envs::task::{Task, TaskOptions, TaskVisitor};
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
//! assert_eq!(nav.visit(&TaskOptions::new(), Budget)?, 150);
//! assert!("boat".parse::<TaskKind>().is_err());
//! # Ok::<(), tmppi_envs::EnvError>(())
//! ```

use crate::EnvError;
use crate::task::{Task, TaskOptions, TaskVisitor};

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
                    $(TaskKind::$variant => {
                        let options = crate::task::options::<$task>(options)?;
                        Ok(visitor.visit(<$task>::new(options)?))
                    })*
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
    use crate::task::Task;

    #[test]
    fn every_task_is_found_by_its_name_and_refuses_what_does_not_apply() {
        for &task in TaskKind::ALL {
            assert_eq!(task.name().parse::<TaskKind>().unwrap(), task);
        }
        let err = "boat".parse::<TaskKind>().unwrap_err().to_string();
        assert!(err.contains("`boat` is not a task (nav2d, racing"), "{err}");
        let track = TaskOptions::from_iter([("track".to_string(), "t.csv".into())]);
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
