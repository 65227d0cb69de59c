//! The `tmppi` command-line tool: glue around the tmppi crates, as a library so that
//! the Python module runs its commands with the same guarantees (locks, checksums,
//! resumption) and files as the binary.
//!
//! ```no_run
//! // `tmppi collect --task nav2d --maps 2 --out runs/data`, from code:
//! let out = tmppi_cli::run_command(["tmppi", "collect", "--task", "nav2d", "--maps", "2", "--out", "runs/data"])?;
//! assert_eq!(out.as_deref(), Some(std::path::Path::new("runs/data")));
//! # Ok::<(), anyhow::Error>(())
//! ```

mod bench;
mod charts;
mod collect;
mod eval;
mod files;
mod plot;
mod reproduce;
mod run;
mod style;
mod train;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use clap::{Parser, Subcommand};

/// Sampling-based model predictive control (MPPI) with a learned warm start.
#[derive(Parser)]
#[command(name = "tmppi", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The tasks, as the registry in tmppi-envs lists them.
pub(crate) use tmppi_envs::registry::TaskKind as Task;

/// A registered task's name.
pub(crate) fn parse_task(text: &str) -> Result<Task, String> {
    text.parse()
        .map_err(|e: tmppi_envs::EnvError| e.to_string())
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Print counts, shapes and per-feature ranges of a dataset folder.
    Info {
        /// The dataset folder.
        dir: PathBuf,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Run one episode of a task with MPPI at the study's settings and write its
    /// trajectory (CSV), a summary (JSON) and a picture (PNG, SVG); or, with --seeds, a
    /// set of episodes in parallel with a table of success rates.
    Run(RunArgs),
    /// Collect a dataset: MPPI on many seeded training maps, recording the feature
    /// history and the plan at every step. Resumes an interrupted collection.
    Collect(collect::CollectArgs),
    /// Train the transformer on a dataset: teacher forcing, Huber loss, Adam, early
    /// stopping on the validation loss. Resumes an interrupted run.
    Train(train::TrainArgs),
    /// Evaluate TransformerMPPI against MPPI on held-out maps: CSVs, the study's
    /// pictures and a report.
    Eval(eval::EvalArgs),
    /// The whole study for a task: collect → train → eval → report, resuming finished
    /// stages.
    Reproduce(reproduce::ReproduceArgs),
    /// Time planning steps (navigation, racing; 1 and 2 threads), the transformer's
    /// batch-1 inference, and with 2 threads the round trip between two CPUs.
    Bench(bench::BenchArgs),
    /// Inspect a dataset.
    #[command(subcommand)]
    Dataset(DatasetCommand),
}

/// Options of `tmppi run`.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct RunArgs {
    /// The task (`nav2d`, `racing`: every registered task).
    #[arg(long, value_parser = parse_task)]
    pub task: Task,
    /// K, samples per planning step (default: the study's largest, 500 for nav2d,
    /// 10000 for racing).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub samples: Option<usize>,
    /// H, the planning horizon (default: 20 for nav2d, 25 for racing).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub horizon: Option<usize>,
    /// The episode seed: map, obstacle motion and MPPI noise.
    #[arg(long, default_value_t = 0, conflicts_with = "seeds", allow_hyphen_values = true, value_parser = parse_seed)]
    pub seed: u64,
    /// Run a set of episodes in parallel instead of one: a range `A-B` (inclusive), a
    /// list `1,5,9`, or both (`0-9,20`). Each episode gets its folder `seed-N` in the
    /// output folder, with `summary.csv` / `summary.json` of the set beside them.
    #[arg(long, value_parser = run::parse_seeds)]
    pub seeds: Option<run::Seeds>,
    /// How many obstacles move.
    #[arg(long, default_value_t = 0, allow_hyphen_values = true, value_parser = parse_count)]
    pub dynamic: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    #[arg(long)]
    pub predict_motion: bool,
    /// Racing: a track CSV (`x_m,y_m,w_tr_right_m,w_tr_left_m`) instead of the built-in
    /// track.
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Racing: scale the track by this factor (to fit a real circuit into the map;
    /// needs --track).
    #[arg(long, requires = "track")]
    pub track_scale: Option<f32>,
    /// Racing: add the heading-error indicator to the cost.
    #[arg(long)]
    pub heading_indicator: bool,
    /// Steps at which the picture shows sampled rollouts and the plan (default: five
    /// evenly spaced over the step budget).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = parse_count)]
    pub snapshots: Option<Vec<usize>>,
    /// Output folder (default: runs/run-TASK-sSEED, or runs/run-TASK-sA-B for a set).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rayon threads, 1 to 4 × the cores (default: all cores).
    #[arg(long, value_parser = parse_threads)]
    pub threads: Option<usize>,
    /// The method that drives the episode, by its name in the evaluation's tables:
    /// `MPPI` (the default), `MPPI+shift`, or a learned one (`TransformerMPPI`,
    /// `TransformerMPPI+candidate` with --model; `Teacher-TMPPI`,
    /// `Teacher-TMPPI+candidate` with --teacher-model).
    #[arg(long, default_value = "MPPI", value_parser = parse_method)]
    pub method: tmppi_learn::method::Method,
    /// The study's model folder (from `tmppi train`), for the TransformerMPPI methods.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The teacher's model folder, for the Teacher-TMPPI methods.
    #[arg(long)]
    pub teacher_model: Option<PathBuf>,
}

/// A method of the evaluation, by name; the compute-matched baselines are MPPI and
/// MPPI+shift at another K, so `run` takes those instead.
pub(crate) fn parse_method(text: &str) -> Result<tmppi_learn::method::Method, String> {
    let method = tmppi_learn::method::Method::from_name(text).map_err(|e| e.to_string())?;
    if method.is_matched() {
        return Err(format!(
            "`{text}` is MPPI or MPPI+shift at the compute-matched K: run `MPPI` or `MPPI+shift` with that --samples"
        ));
    }
    Ok(method)
}

/// A seed: a whole number from 0 to 2⁶⁴ − 1 (negative numbers reach the parser, not the
/// flag parser, so `--seed -1` says what is wrong).
pub(crate) fn parse_seed(text: &str) -> Result<u64, String> {
    whole_number(text, "a seed").map_err(|e| format!("{e} (from 0 to 2^64 - 1)"))
}

/// `text` as a whole number, or what is wrong with it: not a number, negative, or too
/// large for `what`.
fn whole_number<T: std::str::FromStr>(text: &str, what: &str) -> Result<T, String> {
    let digits = text.trim();
    if let Ok(n) = digits.parse() {
        return Ok(n);
    }
    let body = digits.strip_prefix('-').unwrap_or(digits);
    Err(
        if body.is_empty() || !body.bytes().all(|b| b.is_ascii_digit()) {
            format!("`{text}` is not {what}: not a whole number")
        } else if digits.starts_with('-') {
            format!("`{text}` is not {what}: it is negative")
        } else {
            format!("`{text}` is not {what}: it is too large")
        },
    )
}

/// A count ≥ 0.
pub(crate) fn parse_count(text: &str) -> Result<usize, String> {
    whole_number(text, "a count ≥ 0")
}

/// A thread count: 1 to 4 × the machine's cores (more only oversubscribes, and far
/// more exhausts the machine before any work is done).
pub(crate) fn parse_threads(text: &str) -> Result<usize, String> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    match text.trim().parse::<usize>() {
        Ok(t) if (1..=4 * cores).contains(&t) => Ok(t),
        _ => Err(format!(
            "`{text}` is not a thread count from 1 to {} (4 × the {cores} cores)",
            4 * cores
        )),
    }
}

/// A count of at least 1.
pub(crate) fn parse_positive(text: &str) -> Result<usize, String> {
    match whole_number::<usize>(text, "a count ≥ 1")? {
        0 => Err(format!("`{text}` is not a count ≥ 1")),
        n => Ok(n),
    }
}

/// Runs the command `args` name (the first is the program's name, as in
/// `std::env::args`) and returns the folder it wrote, for the commands that write one
/// (`run`, `collect`, `train`, `eval`, `reproduce`); `--help` and a bad argument are
/// errors with clap's text.
pub fn run_command<I, T>(args: I) -> Result<Option<PathBuf>>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    dispatch(Cli::try_parse_from(args)?.command)
}

fn dispatch(command: Command) -> Result<Option<PathBuf>> {
    Ok(match command {
        Command::Run(args) => Some(run::run(&args)?),
        Command::Collect(args) => Some(collect::run(&args)?),
        Command::Train(args) => Some(train::run(&args)?),
        Command::Eval(args) => Some(eval::run(&args)?),
        Command::Reproduce(args) => Some(reproduce::run(&args)?),
        Command::Bench(args) => {
            bench::run(&args)?;
            None
        }
        Command::Dataset(DatasetCommand::Info { dir }) => {
            collect::info(&dir)?;
            None
        }
    })
}

/// The binary: parses the process's arguments (`--help` and `--version` print and
/// exit), runs the command, prints an error as `error: …`.
pub fn main() -> ExitCode {
    let command = Cli::parse().command;
    if !matches!(command, Command::Dataset(_)) {
        note_the_baseline();
    }
    match dispatch(command) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Says, on an x86-64 CPU without AVX2 and FMA, that the planner runs on the SSE2
/// baseline: the same plans, but a libm call per multiply-add.
fn note_the_baseline() {
    if let Some(warning) = tmppi::VectorUnit::slow_baseline_warning() {
        eprintln!("note: {warning}");
    }
}
