//! The `tmppi` command-line tool: glue around the tmppi crates, and as a library its
//! commands as typed [`jobs`], so that the Python module and a Rust caller run them
//! with the same guarantees (locks, checksums, resumption) and files as the binary.
//!
//! ```no_run
//! use tmppi_cli::jobs::CollectJob;
//!
//! // `tmppi collect --task nav2d --maps 2 --out runs/data`, from code:
//! let job = CollectJob { maps: Some(2), out: Some("runs/data".into()), ..Default::default() };
//! assert_eq!(job.run()?, std::path::Path::new("runs/data"));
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

/// The commands as typed jobs: plain data with defaults (clap fills them from the
/// command line, a library caller with `..Default::default()`), each run by `run()`
/// on a registered task, or by `run_task` on a task of the caller's own. The Python
/// module and `tmppi reproduce` build them; no command line is involved.
pub mod jobs {
    pub use crate::collect::CollectJob;
    pub use crate::eval::EvalJob;
    pub use crate::reproduce::{ReproduceJob, TaskSet};
    pub use crate::run::{RunJob, Seeds};
    pub use crate::train::TrainJob;
}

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
    Run(run::RunJob),
    /// Collect a dataset: MPPI on many seeded training maps, recording the feature
    /// history and the plan at every step. Resumes an interrupted collection.
    Collect(collect::CollectJob),
    /// Train the transformer on a dataset: teacher forcing, Huber loss, Adam, early
    /// stopping on the validation loss. Resumes an interrupted run.
    Train(train::TrainJob),
    /// Evaluate TransformerMPPI against MPPI on held-out maps: CSVs, the study's
    /// pictures and a report.
    Eval(eval::EvalJob),
    /// The whole study for a task: collect → train → eval → report, resuming finished
    /// stages.
    Reproduce(reproduce::ReproduceJob),
    /// Time planning steps (navigation, racing; 1 and 2 threads), the transformer's
    /// batch-1 inference, and with 2 threads the round trip between two CPUs.
    Bench(bench::BenchArgs),
    /// Inspect a dataset.
    #[command(subcommand)]
    Dataset(DatasetCommand),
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

/// Refuses a count of 0 among `counts` (what the command line's parser refuses too),
/// naming it: a library caller's job is checked as a command line is.
pub(crate) fn check_counts(counts: &[(&str, Option<usize>)]) -> Result<()> {
    match counts.iter().find(|(_, count)| *count == Some(0)) {
        Some((name, _)) => anyhow::bail!("{name}: must be at least 1, not 0"),
        None => Ok(()),
    }
}

/// A count of at least 1.
pub(crate) fn parse_positive(text: &str) -> Result<usize, String> {
    match whole_number::<usize>(text, "a count ≥ 1")? {
        0 => Err(format!("`{text}` is not a count ≥ 1")),
        n => Ok(n),
    }
}

/// The racing task's options for the track files of a command line (none: the
/// built-in track; several: a list).
pub(crate) fn track_options(
    track: &[PathBuf],
    scale: Option<f32>,
) -> [(&'static str, Option<serde_json::Value>); 2] {
    let path = |p: &PathBuf| serde_json::Value::from(p.display().to_string());
    let track = match track {
        [] => None,
        [one] => Some(path(one)),
        many => Some(many.iter().map(path).collect()),
    };
    [("track", track), ("track_scale", scale.map(Into::into))]
}

/// Says, on stderr, how each track file of a task's description is raced: its scale
/// (and whether the rule chose it), lap, map, obstacles and step budget.
pub(crate) fn note_tracks(description: &serde_json::Value) {
    let tracks = match description.get("track") {
        Some(serde_json::Value::Array(many)) => many.iter().collect(),
        Some(one) => vec![one],
        None => Vec::new(),
    };
    for t in tracks.iter().filter(|t| t.get("scale").is_some()) {
        let number = |key: &str| t[key].as_f64().unwrap_or(f64::NAN);
        let (lo, hi) = (&t["map"]["lo"], &t["map"]["hi"]);
        let side =
            |d: usize| hi[d].as_f64().unwrap_or(f64::NAN) - lo[d].as_f64().unwrap_or(f64::NAN);
        let rule = if t["scale_rule"] == "fitted" {
            format!(
                " (the smallest at which its tightest corner has the lane's {:.1} m radius; \
                 --track-scale overrides it)",
                tmppi_envs::track::MIN_RADIUS
            )
        } else {
            " (given)".to_string()
        };
        eprintln!(
            "track {}: scale {}{rule}; lap {:.0} m, map {:.0} × {:.0} m, {} obstacles, {} steps",
            t["source"].as_str().unwrap_or("?"),
            number("scale") as f32,
            number("length_m"),
            side(0),
            side(1),
            t["obstacles"],
            t["step_budget"],
        );
    }
}

/// Runs a parsed command; returns the folder it wrote, for the commands that write one.
fn dispatch(command: Command) -> Result<Option<PathBuf>> {
    Ok(match command {
        Command::Run(job) => Some(job.run()?),
        Command::Collect(job) => Some(job.run()?),
        Command::Train(job) => Some(job.run()?),
        Command::Eval(job) => Some(job.run()?),
        Command::Reproduce(job) => Some(job.run()?),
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
