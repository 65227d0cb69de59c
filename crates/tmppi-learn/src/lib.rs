//! # tmppi-learn: the learned warm start
//!
//! The transformer that proposes the MPPI mean from the last k feature vectors, its
//! quantile normalisation, the dataset format and the training loop. Not written yet:
//! this crate fixes its place in the workspace, so the ML stack stays out of the core.

/// Length of the feature history the transformer reads (the study's k).
pub const HISTORY: usize = 5;
