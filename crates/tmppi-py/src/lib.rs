//! Python bindings of tmppi: the module `tmppi._tmppi`, wrapped by the Python package
//! `tmppi` (`python/tmppi/`), which adds numpy arrays, gymnasium spaces and keyword
//! defaults.
//!
//! Arrays cross the boundary as little-endian `float32` bytes (`np.frombuffer` on the
//! Python side), so the module needs no numpy at build time. Rust work (planning, whole
//! episodes, loading) runs with the GIL released; the planner's helper threads never
//! call Python.

use std::sync::{Mutex, MutexGuard};

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use tmppi::Real;

mod batch;
mod commands;
mod env;
mod learn;
mod task;

/// How often a long call (a command, a whole episode) looks at Python's signals, so
/// that Ctrl-C stops it.
pub(crate) const SIGNAL_POLL: std::time::Duration = std::time::Duration::from_millis(50);

/// Any error of the Rust side, as Python's `ValueError` with the message.
pub(crate) fn error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The `float32` values of `bytes` (little-endian, as numpy writes them on x86 and ARM).
pub(crate) fn floats(bytes: &[u8], what: &str) -> PyResult<Vec<Real>> {
    if !bytes.len().is_multiple_of(4) {
        return Err(error(format!(
            "{what}: {} bytes is not a whole number of float32 values",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| Real::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// `values` as little-endian `float32` bytes.
pub(crate) fn bytes<'py>(py: Python<'py>, values: &[Real]) -> Bound<'py, PyBytes> {
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    PyBytes::new(py, &raw)
}

/// Locks a mutex without waiting: it is held only while its object plans, steps or
/// resets, so a
/// held lock means a call from inside that work (a callback of the planner's own
/// step) or from another thread at the same time, and waiting would deadlock (the
/// holder may need the GIL this thread holds). A panic while it was held left it
/// poisoned; both are errors.
pub(crate) fn lock<'a, T: ?Sized>(m: &'a Mutex<T>, what: &str) -> PyResult<MutexGuard<'a, T>> {
    m.try_lock().map_err(|e| match e {
        std::sync::TryLockError::WouldBlock => error(format!(
            "the {what} is in use: it cannot be called from inside its own step (a callback) \
             or from two threads at once"
        )),
        std::sync::TryLockError::Poisoned(_) => {
            error(format!("the {what} is broken by an earlier panic"))
        }
    })
}

/// The vector unit the planners run on, on this CPU: `avx512`, `avx2` or `baseline`.
#[pyfunction]
fn vector_unit() -> &'static str {
    tmppi::VectorUnit::default().available().name()
}

/// The warning for a CPU that leaves the planner the slow baseline (x86-64 without AVX2
/// and FMA), or `None`.
#[pyfunction]
fn slow_baseline_warning() -> Option<&'static str> {
    tmppi::VectorUnit::slow_baseline_warning()
}

/// The module.
#[pymodule]
fn _tmppi(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<env::Env>()?;
    m.add_class::<env::Planner>()?;
    m.add_class::<batch::ModelPlanner>()?;
    m.add_class::<learn::Dataset>()?;
    m.add_class::<learn::Model>()?;
    m.add_class::<task::ProgramTask>()?;
    m.add_function(wrap_pyfunction!(env::run_episode, m)?)?;
    m.add_function(wrap_pyfunction!(commands::collect, m)?)?;
    m.add_function(wrap_pyfunction!(commands::train, m)?)?;
    m.add_function(wrap_pyfunction!(commands::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(commands::is_program_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(env::tasks, m)?)?;
    m.add_function(wrap_pyfunction!(vector_unit, m)?)?;
    m.add_function(wrap_pyfunction!(slow_baseline_warning, m)?)?;
    m.add_function(wrap_pyfunction!(env::methods, m)?)?;
    m.add_function(wrap_pyfunction!(env::method_table, m)?)?;
    Ok(())
}
