//! `tmppi.collect`, `train` and `evaluate`: the binary's typed jobs
//! ([`tmppi_cli::jobs`]) built from Python's keyword arguments and run in-process: the
//! same checks, locks, checksums, resumption and files, and no command line (a bad
//! argument's error names the Python argument).
//!
//! A job runs on a thread of its own while the calling thread waits with the GIL
//! released and looks at Python's signals every 50 ms: on Ctrl-C it asks the command to
//! stop ([`tmppi_learn::interrupt`]), waits for it to stop at its next check (a map, a
//! batch, an episode), and raises `KeyboardInterrupt`. What the command leaves is what a
//! killed run leaves: the same call resumes it.

use std::path::PathBuf;
use std::sync::mpsc;

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use tmppi_cli::jobs::{CollectJob, EvalJob, TrainJob};
use tmppi_envs::registry::TaskKind;
use tmppi_learn::interrupt;

use crate::{SIGNAL_POLL, error};

/// `tmppi.collect`: the [`CollectJob`] of these arguments; returns the dataset folder.
#[pyfunction]
#[pyo3(signature = (task, *, out=None, profile="quick".to_string(), maps=None, samples=None, teacher=false))]
pub fn collect(
    py: Python<'_>,
    task: &str,
    out: Option<PathBuf>,
    profile: String,
    maps: Option<usize>,
    samples: Option<usize>,
    teacher: bool,
) -> PyResult<PathBuf> {
    let job = CollectJob {
        task: registered(task)?,
        profile,
        maps,
        samples,
        out,
        teacher,
        ..CollectJob::default()
    };
    run_interruptibly(py, || job.run())
}

/// `tmppi.train`: the [`TrainJob`] of these arguments; returns the model folder.
#[pyfunction]
#[pyo3(signature = (data, *, out=None, profile="quick".to_string(), epochs=None))]
pub fn train(
    py: Python<'_>,
    data: Vec<PathBuf>,
    out: Option<PathBuf>,
    profile: String,
    epochs: Option<usize>,
) -> PyResult<PathBuf> {
    let job = TrainJob {
        data,
        profile,
        epochs,
        out,
    };
    run_interruptibly(py, || job.run())
}

/// `tmppi.evaluate`: the [`EvalJob`] of these arguments; returns the evaluation folder.
#[pyfunction]
#[pyo3(signature = (task, model, *, out=None, profile="quick".to_string(), teacher_model=None, episodes=None, samples=None, moving=None, first_seed=None, track=None, track_scale=None))]
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    py: Python<'_>,
    task: &str,
    model: PathBuf,
    out: Option<PathBuf>,
    profile: String,
    teacher_model: Option<PathBuf>,
    episodes: Option<usize>,
    samples: Option<Vec<usize>>,
    moving: Option<Vec<usize>>,
    first_seed: Option<u64>,
    track: Option<PathBuf>,
    track_scale: Option<f32>,
) -> PyResult<PathBuf> {
    let job = EvalJob {
        task: registered(task)?,
        model,
        teacher_model,
        profile,
        episodes,
        samples,
        moving,
        track,
        track_scale,
        first_seed,
        out,
    };
    run_interruptibly(py, || job.run())
}

/// The registered task of a name, or an error naming the argument.
fn registered(task: &str) -> PyResult<TaskKind> {
    task.parse().map_err(|e| error(format!("task: {e}")))
}

/// Runs `job` on a thread of its own while this one watches Python's signals; returns
/// the folder it wrote. On Ctrl-C the job is asked to stop at its next check, and
/// `KeyboardInterrupt` is raised once it has.
fn run_interruptibly<E: std::fmt::Display>(
    py: Python<'_>,
    job: impl FnOnce() -> Result<PathBuf, E> + Send,
) -> PyResult<PathBuf> {
    interrupt::clear();
    std::thread::scope(|scope| {
        let (done, mut finished) = mpsc::channel();
        let worker = scope.spawn(move || {
            let result = job().map_err(|e| format!("{e:#}"));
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
