//! # tmppi-envs: the study's two tasks
//!
//! Both tasks share one closed loop: plan with MPPI from the true state, apply the
//! first control for dt = 0.1 s (forward Euler), advance the moving obstacles; the
//! stage cost is evaluated at the new state and the episode cost is their sum; an
//! episode ends on success, on collision or at the step budget.
//!
//! - [`nav2d`]: a unicycle from (−9, −9) to (9, 9) among 15 discs;
//!   c(x) = ‖p − goal‖ + 10000 · collision.
//! - [`racing`]: a kinematic bicycle laps a closed [`track::Track`] among 50 discs;
//!   c = 2 e_c² + 3 e_l² + 2 (v − 8)² + 10000 · collision against a reference ahead.
//!
//! Each task is an [`episode::Env`]; [`episode::run_episode`] is the loop that
//! `run`, `collect` and `eval` share, with [`episode::Observer`]s for what they record.
//! The tasks are registered once, in [`task`]; every command reaches them through it.
//!
//! ```
//! use tmppi::{Controller, Mppi};
//! use tmppi_envs::episode::{Env, run_episode};
//! use tmppi_envs::nav2d::{NavConfig, NavEnv};
//!
//! let mut env = NavEnv::new(NavConfig::default(), 0)?;
//! let config = tmppi::MppiConfig { samples: 100, ..env.default_mppi() };
//! let mut mppi = Mppi::new(config, env.dynamics(), env.planning_cost(20))?;
//! mppi.reset(0);
//! let outcome = run_episode(&mut env, &mut mppi, &mut [])?;
//! assert!(outcome.steps <= 150);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod bounds;
pub mod episode;
pub mod field;
pub mod nav2d;
pub mod obstacles;
pub mod point;
pub mod program;
pub mod racing;
pub mod registry;
pub mod task;
pub mod track;

pub use tmppi::Real;

/// The simulation time step of both tasks (s).
pub const DT: Real = 0.1;

/// The stage-cost penalty of a colliding state.
pub const COLLISION_PENALTY: Real = 10_000.0;

pub use tmppi::fastmath::wrap_angle;

/// Why a task could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A field of a task config is out of range.
    #[error("invalid `{field}`: {reason}")]
    InvalidConfig {
        /// The field at fault.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// Obstacle placement found no free spot.
    #[error("could not place obstacle {index} of {count} after {tries} tries")]
    Placement {
        /// The obstacle that did not fit.
        index: usize,
        /// How many were asked for.
        count: usize,
        /// Tries spent on it.
        tries: usize,
    },
    /// A track could not be loaded.
    #[error(transparent)]
    Track(#[from] track::TrackError),
}
