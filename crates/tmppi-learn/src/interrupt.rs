//! Stopping a long pipeline from outside: [`request`] asks every running
//! [`collect`](crate::collect::collect), [`train`](crate::train::train) and
//! [`evaluate`](crate::eval::evaluate) of the process to stop at its next check, with
//! [`LearnError::Interrupted`]. What they leave on disk is what a killed run leaves: the
//! next run with the same arguments resumes it.
//!
//! The checks are a fraction of a second apart on the study's profiles, so that Ctrl-C
//! answers within half a second: every step of an episode (collecting, evaluating, the
//! timings of the cost–time front, the held-out example), every training batch, every
//! batch of a validation pass and every decoding step of the autoregressive one, and
//! every picture a command draws (the binary's `tmppi_cli` checks there too).
//!
//! It is process-wide, as a signal is: a host that turns Ctrl-C into a request (the
//! Python module does) calls [`clear`] before it starts the next call.
//!
//! ```
//! use tmppi_learn::{LearnError, interrupt};
//!
//! interrupt::request();
//! assert!(matches!(interrupt::check(), Err(LearnError::Interrupted)));
//! interrupt::clear();
//! assert!(interrupt::check().is_ok());
//! ```

use std::sync::atomic::{AtomicBool, Ordering};

use crate::LearnError;

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Asks the running pipelines to stop.
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Withdraws the request, before the next call.
pub fn clear() {
    REQUESTED.store(false, Ordering::SeqCst);
}

/// Whether a stop was requested (for a loop that ends itself, such as an episode's
/// [`Observer::stop`](tmppi_envs::episode::Observer::stop)).
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}

/// [`LearnError::Interrupted`] if a stop was requested.
pub fn check() -> Result<(), LearnError> {
    if requested() {
        Err(LearnError::Interrupted)
    } else {
        Ok(())
    }
}
