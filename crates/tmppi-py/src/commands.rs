//! The commands `tmppi collect`, `train` and `eval` (any command of the binary), run
//! in-process by the binary's own code: the same checks, locks, checksums, resumption
//! and files.
//!
//! The command runs on a thread of its own while the calling thread waits with the GIL
//! released and looks at Python's signals every 50 ms: on Ctrl-C it asks the command to
//! stop ([`tmppi_learn::interrupt`]), waits for it to stop at its next check (a map, a
//! batch, an episode), and raises `KeyboardInterrupt`. What the command leaves is what a
//! killed run leaves: the same call resumes it.

use std::path::PathBuf;
use std::sync::mpsc;

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use tmppi_learn::interrupt;

use crate::{SIGNAL_POLL, error};

/// Runs `tmppi ARGS…` and returns the folder it wrote (`None` for the commands that
/// write none).
#[pyfunction]
pub fn command(py: Python<'_>, args: Vec<String>) -> PyResult<Option<PathBuf>> {
    interrupt::clear();
    let argv: Vec<String> = std::iter::once("tmppi".to_string()).chain(args).collect();
    std::thread::scope(|scope| {
        let (done, mut finished) = mpsc::channel();
        let worker = scope.spawn(move || {
            let result = tmppi_cli::run_command(argv).map_err(|e| format!("{e:#}"));
            // The receiver waits until this arrives (or the thread ends).
            let _ = done.send(());
            result
        });
        let mut stopped_by = None;
        loop {
            let waiting = &mut finished;
            let waited = py.detach(move || waiting.recv_timeout(SIGNAL_POLL));
            if !matches!(waited, Err(mpsc::RecvTimeoutError::Timeout)) {
                break;
            }
            if let Err(signal) = py.check_signals() {
                interrupt::request();
                stopped_by = Some(signal);
                // The command stops at its next check.
                let waiting = &mut finished;
                let _ = py.detach(move || waiting.recv());
                break;
            }
        }
        let result = py.detach(|| worker.join());
        interrupt::clear();
        if let Some(signal) = stopped_by {
            return Err(signal);
        }
        match result {
            Ok(outcome) => outcome.map_err(error),
            Err(_) => Err(PyRuntimeError::new_err(
                "the command panicked (a bug: please report it with its arguments)",
            )),
        }
    })
}
