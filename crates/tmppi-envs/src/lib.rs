//! # tmppi-envs: the study's two tasks
//!
//! Navigation in 2D among static and moving obstacles, and autonomous racing on a
//! track with obstacles, as planning problems for [`tmppi`]. The tasks themselves are
//! the next piece of work; this crate fixes their place in the workspace.

/// The simulation time step of both tasks, in seconds.
pub const DT: tmppi::Real = 0.1;
