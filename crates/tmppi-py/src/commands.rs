//! `tmppi.collect`, `train` and `evaluate`: the binary's typed jobs
//! ([`tmppi_cli::jobs`]) built from Python's keyword arguments and run in-process: the
//! same checks, locks, checksums, resumption and files, and no command line (a bad
//! argument's error names the Python argument).
//!
//! The task is a registered task's name, with a profile (`quick`, `paper`, a TOML
//! file), or a task defined in Python ([`ProgramTask`], `tmppi.Task`), with its settings
//! given as a profile's section (`section`, JSON: collect, train, eval and teacher, as
//! `[TASK.collect]`, … of a profile file; the Python side makes it from its keyword
//! arguments): a profile of that one section, named after the task, made in code.
//!
//! A job runs on a thread of its own while the calling thread waits with the GIL
//! released and looks at Python's signals every 50 ms: on Ctrl-C it asks the command to
//! stop ([`tmppi_learn::interrupt`]), waits for it to stop at its next check (a step of
//! an episode or of a timing, a batch, a decoding step, a picture: within half a second),
//! and raises `KeyboardInterrupt`. What the command leaves is what a
//! killed run leaves: the same call resumes it. A task defined in Python takes the GIL
//! on the job's threads for its `reset`, once an episode.
//!
//! A job's parallel work runs on a rayon pool of this process ([`process_pool`]), not on
//! rayon's global pool: a pool's threads do not survive `os.fork`, so a forked child
//! builds a pool of its own, and its commands run as in any process.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, mpsc};

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use tmppi_cli::jobs::{CollectJob, EvalJob, TrainJob};
use tmppi_envs::program::{IDENTITY, ProgramTask as Program};
use tmppi_envs::registry::TaskKind;
use tmppi_envs::task::Task as _;
use tmppi_learn::dataset::Manifest;
use tmppi_learn::interrupt;
use tmppi_learn::model::Architecture;
use tmppi_learn::profile::{Profile, TaskProfile};

use crate::task::ProgramTask;
use crate::{SIGNAL_POLL, error};

/// The task of a job: a registered one by name, or one defined in Python.
enum TaskArg {
    Registered(TaskKind),
    Program(Program),
}

/// `task` (a registered task's name or a `ProgramTask`), or an error naming the
/// argument.
fn task_arg(task: &Bound<'_, PyAny>) -> PyResult<TaskArg> {
    if let Ok(program) = task.cast::<ProgramTask>() {
        return Ok(TaskArg::Program(program.get().inner.clone()));
    }
    let name: String = task.extract().map_err(|_| {
        error("task: give a registered task's name (tmppi.tasks()) or a tmppi.Task")
    })?;
    registered(&name).map(TaskArg::Registered)
}

/// The profile of a task defined in Python: `section` (JSON, a profile's section) under
/// the task's name, the profile named `name`.
fn program_profile(task: &str, name: &str, section: Option<&str>) -> PyResult<Profile> {
    let section =
        section.ok_or_else(|| error(format!("section: the task `{task}` needs its settings")))?;
    let settings: TaskProfile = serde_json::from_str(section)
        .map_err(|e| error(format!("the settings of the task `{task}`: {e}")))?;
    let profile = Profile {
        name: name.into(),
        tasks: [(task.to_string(), settings)].into(),
    };
    profile
        .check("", &format!("the settings of the task `{task}`"))
        .map_err(error)?;
    Ok(profile)
}

/// `tmppi.collect`: the [`CollectJob`] of these arguments; returns the dataset folder.
#[pyfunction]
#[pyo3(signature = (task, *, out=None, profile="quick".to_string(), maps=None, samples=None, teacher=false, track=Vec::new(), track_scale=None, section=None))]
#[allow(clippy::too_many_arguments)]
pub fn collect(
    py: Python<'_>,
    task: &Bound<'_, PyAny>,
    out: Option<PathBuf>,
    profile: String,
    maps: Option<usize>,
    samples: Option<usize>,
    teacher: bool,
    track: Vec<PathBuf>,
    track_scale: Option<f32>,
    section: Option<String>,
) -> PyResult<PathBuf> {
    let mut job = CollectJob {
        profile,
        maps,
        samples,
        out,
        teacher,
        track,
        track_scale,
        ..CollectJob::default()
    };
    match task_arg(task)? {
        TaskArg::Registered(kind) => {
            job.task = kind;
            run_interruptibly(py, || job.run())
        }
        TaskArg::Program(task) => {
            refuse_track(&task, &job.track, job.track_scale)?;
            let profile = program_profile(task.name(), &job.profile, section.as_deref())?;
            run_interruptibly(py, || job.run_task(task, &profile))
        }
    }
}

/// `tmppi.train`: the [`TrainJob`] of these arguments; returns the model folder. With
/// `section` (the datasets are of a task defined in Python) the profile is that
/// section under the first dataset's task; `architecture` (`mlp`, `transformer`)
/// overrides the profile's.
#[pyfunction]
#[pyo3(signature = (data, *, out=None, profile="quick".to_string(), epochs=None, architecture=None, section=None))]
pub fn train(
    py: Python<'_>,
    data: Vec<PathBuf>,
    out: Option<PathBuf>,
    profile: String,
    epochs: Option<usize>,
    architecture: Option<String>,
    section: Option<String>,
) -> PyResult<PathBuf> {
    let architecture = architecture
        .map(|a| {
            serde_json::from_value::<Architecture>(serde_json::Value::String(a.clone()))
                .map_err(|_| error(format!("architecture: `{a}` is not `mlp` or `transformer`")))
        })
        .transpose()?;
    let mut settings = match (&section, data.first()) {
        (Some(section), Some(first)) => {
            let manifest = Manifest::load(first)
                .map_err(|e| error(format!("cannot open the dataset {}: {e}", first.display())))?;
            program_profile(&manifest.task, &profile, Some(section))?
        }
        _ => Profile::resolve(&profile).map_err(error)?,
    };
    if let Some(architecture) = architecture {
        for task in settings.tasks.values_mut() {
            task.train.architecture = architecture;
            if let Some(teacher) = &mut task.teacher {
                teacher.train.architecture = architecture;
            }
        }
    }
    let job = TrainJob {
        data,
        profile,
        epochs,
        out,
    };
    run_interruptibly(py, || job.run_with(&settings))
}

/// Whether the dataset in `dir` is of a task made of programs (a task defined in
/// Python): its manifest's task description holds their checksums. False where it
/// does not load (the job says why).
#[pyfunction]
pub fn is_program_dataset(dir: PathBuf) -> bool {
    Manifest::load(&dir).is_ok_and(|m| m.task_config.get(IDENTITY).is_some())
}

/// `tmppi.evaluate`: the [`EvalJob`] of these arguments; returns the evaluation folder.
#[pyfunction]
#[pyo3(signature = (task, model, *, out=None, profile="quick".to_string(), teacher_model=None, episodes=None, samples=None, moving=None, first_seed=None, track=Vec::new(), track_scale=None, section=None))]
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    py: Python<'_>,
    task: &Bound<'_, PyAny>,
    model: PathBuf,
    out: Option<PathBuf>,
    profile: String,
    teacher_model: Option<PathBuf>,
    episodes: Option<usize>,
    samples: Option<Vec<usize>>,
    moving: Option<Vec<usize>>,
    first_seed: Option<u64>,
    track: Vec<PathBuf>,
    track_scale: Option<f32>,
    section: Option<String>,
) -> PyResult<PathBuf> {
    let mut job = EvalJob {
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
        ..EvalJob::default()
    };
    match task_arg(task)? {
        TaskArg::Registered(kind) => {
            job.task = kind;
            run_interruptibly(py, || job.run())
        }
        TaskArg::Program(task) => {
            refuse_track(&task, &job.track, job.track_scale)?;
            let profile = program_profile(task.name(), &job.profile, section.as_deref())?;
            run_interruptibly(py, || job.run_task(task, &profile))
        }
    }
}

/// An error when a track is given for a task defined in Python (racing's option).
fn refuse_track(
    task: &impl tmppi_envs::task::Task,
    track: &[PathBuf],
    scale: Option<f32>,
) -> PyResult<()> {
    if !track.is_empty() || scale.is_some() {
        return Err(error(format!(
            "track: the task `{}` has no track (racing's option)",
            task.name()
        )));
    }
    Ok(())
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
    let pool = process_pool()?;
    std::thread::scope(|scope| {
        let (done, mut finished) = mpsc::channel();
        let worker = scope.spawn(move || {
            let result = pool.install(|| job().map_err(|e| format!("{e:#}")));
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

/// The rayon pool the commands of this process run on, built on first use, and again in
/// a forked child: the threads of a pool built before `os.fork` exist only in the
/// parent, and work handed to them would wait forever. The parent's pool is left as it
/// is in the child (dropping it would signal threads that are not there).
fn process_pool() -> PyResult<Arc<rayon::ThreadPool>> {
    static POOL: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>> = Mutex::new(None);
    let me = std::process::id();
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    match pool.take() {
        Some((process, built)) if process == me => {
            *pool = Some((process, built));
        }
        inherited => {
            std::mem::forget(inherited);
            let built = rayon::ThreadPoolBuilder::new()
                .thread_name(|i| format!("tmppi-command-{i}"))
                .build()
                .map_err(|e| error(format!("cannot start the command threads: {e}")))?;
            *pool = Some((me, Arc::new(built)));
        }
    }
    Ok(pool.as_ref().expect("just set").1.clone())
}
