//! Stopping a long pipeline from outside: [`request`] asks every running
//! [`collect`](crate::collect::collect), [`train`](crate::train::train) and
//! [`evaluate`](crate::eval::evaluate) of the process to stop at its next check (a map, a
//! batch, an episode), with [`LearnError::Interrupted`]. What they leave on disk is what a
//! killed run leaves: the next run with the same arguments resumes it.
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

/// [`LearnError::Interrupted`] if a stop was requested.
pub fn check() -> Result<(), LearnError> {
    if REQUESTED.load(Ordering::Relaxed) {
        Err(LearnError::Interrupted)
    } else {
        Ok(())
    }
}
