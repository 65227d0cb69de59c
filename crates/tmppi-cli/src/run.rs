//! `tmppi run`: one episode with MPPI, its trajectory, summary and picture.

use std::fmt::Write as _;
use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use tmppi::{Controller, MppiConfig, Real};
use tmppi_envs::episode::{Env, EpisodeOutcome, Observer, StepRecord, run_episode};
use tmppi_envs::task::{Task, TaskVisitor};
use tmppi_learn::method::{BoxedPolicy, Method};
use tmppi_learn::stats::{MeanCi, OutcomeSummary, Rate};
use tmppi_learn::train::{Labels, TrainedModel};

use tmppi_learn::files::{FOLDER_MARKER, FolderKind, LOCK, claim_episode_folder, claim_folder};

use crate::check_counts;
use crate::collect::print_stdout;
use crate::files::{write_atomic, write_json};
use crate::plot::{Scene, Snapshot, draw_scene};

/// Rollouts drawn per snapshot.
const ROLLOUTS_DRAWN: usize = 16;

/// Records what the picture and the files need.
struct Recorder {
    snapshot_steps: Vec<usize>,
    /// The state before each step, then the final state.
    states: Vec<Vec<Real>>,
    rows: String,
    /// Obstacle centres before each step, then the final ones.
    obstacles: Vec<Vec<[Real; 2]>>,
    snapshots: Vec<Snapshot>,
    /// The diagnostics of the last planning step, written with its step.
    diagnostics: String,
}

impl Recorder {
    fn new(snapshot_steps: Vec<usize>) -> Self {
        Self {
            snapshot_steps,
            states: Vec::new(),
            rows: String::new(),
            obstacles: Vec::new(),
            snapshots: Vec::new(),
            diagnostics: String::new(),
        }
    }
}

/// The positions of `states` (one after another) of `env`'s task.
fn positions<E: Env>(env: &E, states: &[Real]) -> Vec<[Real; 2]> {
    let n = env.state().len();
    states.chunks_exact(n).map(|x| env.position_of(x)).collect()
}

impl<E: Env> Observer<E, BoxedPolicy<E>> for Recorder {
    fn on_start(&mut self, env: &E) {
        self.obstacles.push(env.obstacles().centres().to_vec());
    }

    fn on_plan(&mut self, index: usize, env: &E, policy: &BoxedPolicy<E>) {
        let mppi = policy.sampler();
        let s = policy.solution();
        self.diagnostics = format!(
            "{},{},{},{},{:?}",
            s.min_cost, s.mean_cost, s.effective_sample_size, s.collision_share, s.status
        );
        if !self.snapshot_steps.contains(&index) {
            return;
        }
        let state = env.state();
        let n = state.len();
        let plan = &s.plan;
        let hm = plan.len();
        let horizon = hm / mppi.bounds().dim();
        let mut states = vec![0.0; horizon * n];
        mppi.rollout_states(state, plan, &mut states);
        let planned = positions(env, &states);
        let k = mppi.sample_count();
        let stride = (k / ROLLOUTS_DRAWN).max(1);
        let mut sample = vec![0.0; hm];
        let rollouts = (0..k)
            .step_by(stride)
            .take(ROLLOUTS_DRAWN)
            .map(|s| {
                mppi.sample(s, &mut sample);
                mppi.rollout_states(state, &sample, &mut states);
                positions(env, &states)
            })
            .collect();
        self.snapshots.push(Snapshot {
            step: index,
            position: env.position(),
            rollouts,
            plan: planned,
        });
    }

    fn on_step(&mut self, record: &StepRecord<'_>, env: &E) {
        let row = &mut self.rows;
        let _ = write!(row, "{}", record.index);
        for v in record.state.iter().chain(record.control) {
            let _ = write!(row, ",{v}");
        }
        let _ = writeln!(
            row,
            ",{},{:.4},{:?},{}",
            record.result.stage_cost,
            record.planning_time.as_secs_f64() * 1e3,
            record.result.termination,
            self.diagnostics
        );
        self.states.push(record.state.to_vec());
        self.obstacles.push(env.obstacles().centres().to_vec());
    }

    fn on_end(&mut self, outcome: &EpisodeOutcome, env: &E) {
        let row = &mut self.rows;
        let _ = write!(row, "{}", outcome.steps);
        for v in env.state() {
            let _ = write!(row, ",{v}");
        }
        let _ = writeln!(row, "{}", ",".repeat(env.control_names().len() + 8));
        self.states.push(env.state().to_vec());
    }
}

/// Every how long a plain progress line is written where stderr is not a terminal.
const PLAIN_EVERY: Duration = Duration::from_secs(10);

/// Progress as plain lines on stderr, for where it is not a terminal (a log, a pipe),
/// which a progress bar leaves blank: the first one at once, then one every
/// [`PLAIN_EVERY`], so a run of seconds per step still says how far it is.
struct PlainLines {
    label: String,
    total: usize,
    unit: &'static str,
    started: Instant,
    last: Option<Instant>,
}

impl PlainLines {
    /// Lines for `total` `unit`s of `label`, or None where stderr is a terminal (the bar
    /// shows it there).
    fn new(label: String, total: usize, unit: &'static str) -> Option<Self> {
        (!std::io::stderr().is_terminal()).then(|| Self {
            label,
            total,
            unit,
            started: Instant::now(),
            last: None,
        })
    }

    /// Says `done` of the total (and `more`) if a line is due.
    fn tick(&mut self, done: usize, more: &str) {
        let now = Instant::now();
        if self.last.is_some_and(|t| now - t < PLAIN_EVERY) {
            return;
        }
        self.last = Some(now);
        eprintln!(
            "{}: {done}/{} {}{more}, {:.0} s",
            self.label,
            self.total,
            self.unit,
            (now - self.started).as_secs_f64()
        );
    }
}

/// A progress bar over the step budget (plain lines where stderr is not a terminal).
struct Progressbar {
    bar: ProgressBar,
    lines: Option<PlainLines>,
}

impl<E: Env, P> Observer<E, P> for Progressbar {
    fn on_step(&mut self, record: &StepRecord<'_>, _env: &E) {
        self.bar.inc(1);
        let ms = record.planning_time.as_secs_f64() * 1e3;
        if record.index.is_multiple_of(10) {
            self.bar.set_message(format!("{ms:.2} ms/step"));
        }
        if let Some(lines) = &mut self.lines {
            lines.tick(
                record.index + 1,
                &format!(", {ms:.2} ms planning the last one"),
            );
        }
    }
    fn on_end(&mut self, outcome: &EpisodeOutcome, _env: &E) {
        self.bar.finish_with_message(format!(
            "{:?} after {} steps, cost {:.1}",
            outcome.termination, outcome.steps, outcome.cost
        ));
    }
}

/// What `summary.json` holds.
#[derive(serde::Serialize)]
struct Summary<'a, C: serde::Serialize> {
    task: &'static str,
    seed: u64,
    method: &'static str,
    model: Option<String>,
    mppi: &'a MppiConfig,
    task_config: &'a C,
    track: Option<serde_json::Value>,
    termination: tmppi_envs::episode::Termination,
    success: bool,
    collision: bool,
    steps: usize,
    cost: f64,
    mean_planning_ms: f64,
    max_planning_ms: f64,
    files: Vec<&'static str>,
}

/// The seeds of `--seeds`, in the order given.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Seeds(pub Vec<u64>);

/// The most episodes one `--seeds` may ask for.
const MAX_SEEDS: u64 = 100_000;

/// Parses `A-B`, `1,5,9` or a mix (`0-9,20`) into distinct seeds. A negative seed
/// (`-1-3`, `2--1`) is named as negative, not taken for a range's dash.
pub fn parse_seeds(text: &str) -> Result<Seeds, String> {
    let number = |t: &str| crate::parse_seed(t.trim());
    let mut seeds = Vec::new();
    for part in text.split(',') {
        if let Some(rest) = part.trim_start().strip_prefix('-') {
            // `-1-3`: the first seed is negative.
            let first = rest.split('-').next().unwrap_or_default();
            return Err(number(&format!("-{first}")).err().map_or_else(
                || format!("`{part}` is not a seed or a range A-B"),
                |e| format!("{e}, in `{part}`"),
            ));
        }
        let (first, last) = match part.split_once('-') {
            Some((a, b)) => (number(a)?, number(b)?),
            None => (number(part)?, number(part)?),
        };
        if first > last {
            return Err(format!("the range `{part}` runs backwards"));
        }
        if last - first >= MAX_SEEDS || seeds.len() as u64 + last - first >= MAX_SEEDS {
            return Err(format!("more than {MAX_SEEDS} seeds"));
        }
        seeds.extend(first..=last);
    }
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!("seed {} is listed twice", w[0]));
    }
    Ok(Seeds(seeds))
}

/// `tmppi run` as a job: one episode of a task (or a set of them) with a method, its
/// trajectory, summary and picture. Plain data (see [`crate::jobs`]); [`RunJob::run`]
/// runs it on the registered task, [`RunJob::run_task`] on a task of the caller's own.
#[derive(clap::Args, Debug, Clone)]
pub struct RunJob {
    /// The task (`nav2d`, `racing`: every registered task).
    #[arg(long, value_parser = crate::parse_task)]
    pub task: crate::Task,
    /// K, samples per planning step (default: the study's largest, 500 for nav2d,
    /// 10000 for racing).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub samples: Option<usize>,
    /// H, the planning horizon (default: 20 for nav2d, 25 for racing).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub horizon: Option<usize>,
    /// The episode seed: map, obstacle motion and MPPI noise.
    #[arg(long, default_value_t = 0, conflicts_with = "seeds", allow_hyphen_values = true, value_parser = crate::parse_seed)]
    pub seed: u64,
    /// Run a set of episodes in parallel instead of one: a range `A-B` (inclusive), a
    /// list `1,5,9`, or both (`0-9,20`). Each episode gets its folder `seed-N` in the
    /// output folder, with `summary.csv` / `summary.json` of the set beside them.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_seeds)]
    pub seeds: Option<Seeds>,
    /// How many obstacles move.
    #[arg(long, default_value_t = 0, allow_hyphen_values = true, value_parser = crate::parse_count)]
    pub dynamic: usize,
    /// Predict moving obstacles at constant velocity inside the rollouts.
    #[arg(long)]
    pub predict_motion: bool,
    /// Racing: a track CSV (`x_m,y_m,w_tr_right_m,w_tr_left_m`) instead of the built-in
    /// track, on a map fitted to it; repeat it for a set (the episode of seed s on
    /// track s mod n).
    #[arg(long)]
    pub track: Vec<PathBuf>,
    /// Racing: scale a single track file by this factor (default: the smallest scale at
    /// which its tightest corner fits the lane, printed).
    #[arg(long, requires = "track")]
    pub track_scale: Option<f32>,
    /// Racing: add the heading-error indicator to the cost.
    #[arg(long)]
    pub heading_indicator: bool,
    /// Steps at which the picture shows sampled rollouts and the plan (default: five
    /// evenly spaced over the step budget).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = crate::parse_count)]
    pub snapshots: Option<Vec<usize>>,
    /// Output folder (default: runs/run-TASK-sSEED, or runs/run-TASK-sA-B for a set).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rayon threads, 1 to 4 × the cores (default: all cores).
    #[arg(long, value_parser = crate::parse_threads)]
    pub threads: Option<usize>,
    /// The method that drives the episode, by its name in the evaluation's tables:
    /// `MPPI` (the default), `MPPI+shift`, or a learned one (`TransformerMPPI`,
    /// `TransformerMPPI+candidate` with --model; `Teacher-TMPPI`,
    /// `Teacher-TMPPI+candidate` with --teacher-model).
    #[arg(long, default_value = "MPPI", value_parser = crate::parse_method)]
    pub method: tmppi_learn::method::Method,
    /// The study's model folder (from `tmppi train`), for the TransformerMPPI methods.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The teacher's model folder, for the Teacher-TMPPI methods.
    #[arg(long)]
    pub teacher_model: Option<PathBuf>,
}

impl Default for RunJob {
    fn default() -> Self {
        Self {
            task: crate::Task::Nav2d,
            samples: None,
            horizon: None,
            seed: 0,
            seeds: None,
            dynamic: 0,
            predict_motion: false,
            track: Vec::new(),
            track_scale: None,
            heading_indicator: false,
            snapshots: None,
            out: None,
            threads: None,
            method: tmppi_learn::method::Method::Mppi,
            model: None,
            teacher_model: None,
        }
    }
}

impl RunJob {
    /// Runs the episode (or the set) on the registered task `self.task`; returns the
    /// output folder.
    pub fn run(&self) -> Result<PathBuf> {
        let [track, track_scale] = crate::track_options(&self.track, self.track_scale);
        let options = tmppi_envs::task::given([
            (
                "moving_obstacles",
                (self.dynamic > 0).then(|| self.dynamic.into()),
            ),
            ("predict_motion", self.predict_motion.then_some(true.into())),
            track,
            track_scale,
            (
                "heading_indicator",
                self.heading_indicator.then_some(true.into()),
            ),
        ]);
        self.task.visit(&options, RunVisitor { job: self })?
    }

    /// Refuses a model the method does not use (it would be ignored), naming the
    /// methods that would use it.
    fn check_models_used(&self) -> Result<()> {
        for (given, flag, labels) in [
            (self.model.is_some(), "--model", Labels::Collector),
            (
                self.teacher_model.is_some(),
                "--teacher-model",
                Labels::Teacher,
            ),
        ] {
            let users: Vec<&str> = Method::ALL
                .into_iter()
                .filter(|m| m.learned().is_some_and(|(l, _)| l == labels))
                .map(Method::name)
                .collect();
            if given && !users.contains(&self.method.name()) {
                anyhow::bail!(
                    "{flag} is given, but the method {} does not use it: give --method {} \
                     (which use {flag}), or leave {flag} out",
                    self.method.name(),
                    users.join(" or ")
                );
            }
        }
        Ok(())
    }

    /// Runs the episode (or the set) on `task`, any [`Task`] (`self.task` and the task
    /// options `predict_motion`, `track`, `track_scale` and `heading_indicator` are not
    /// read: the task is given; `dynamic` is); returns the output folder.
    pub fn run_task<T: Task>(&self, task: T) -> Result<PathBuf> {
        check_counts(&[("samples", self.samples), ("horizon", self.horizon)])?;
        if let Some(threads) = self.threads {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build_global()
                .context("cannot set up the thread pool")?;
        }
        let name = task.name();
        let out = self.out.clone().unwrap_or_else(|| match &self.seeds {
            Some(Seeds(s)) => {
                PathBuf::from(format!("runs/run-{name}-s{}-{}", s[0], s[s.len() - 1]))
            }
            None => PathBuf::from(format!("runs/run-{name}-s{}", self.seed)),
        });
        self.check_models_used()?;
        // The model of the method's role (the study's or the teacher's), if it is learned.
        let folder = match self.method.learned() {
            Some((Labels::Collector, _)) => self.model.as_ref(),
            Some((Labels::Teacher, _)) => self.teacher_model.as_ref(),
            None => None,
        };
        let described = task.describe();
        crate::note_tracks(&described);
        let model = folder
            .map(|dir| -> Result<TrainedModel> {
                let model = TrainedModel::load(dir)
                    .with_context(|| format!("cannot load the model {}", dir.display()))?;
                model.check_task(name, &described)?;
                Ok(model)
            })
            .transpose()?;
        let track = described.get("track").cloned();
        let map = task.map();
        let make = |seed| Ok(task.episode(seed, self.dynamic)?);
        let scene = |env: &T::Env| Scene::of_map(&map, env.obstacles().radius());
        run_set(self, &out, model.as_ref(), make, &described, track, scene)?;
        Ok(out)
    }
}

/// [`RunJob::run_task`] for a registered task.
struct RunVisitor<'a> {
    job: &'a RunJob,
}

impl TaskVisitor for RunVisitor<'_> {
    type Output = Result<PathBuf>;

    fn visit<T: Task>(self, task: T) -> Result<PathBuf> {
        self.job.run_task(task)
    }
}

/// One episode of a set, as `summary.csv` lists it.
#[derive(serde::Serialize)]
struct EpisodeRow {
    seed: u64,
    termination: tmppi_envs::episode::Termination,
    steps: usize,
    cost: f64,
    mean_planning_ms: f64,
    folder: String,
}

impl EpisodeRow {
    /// The columns, named: header and row come from this one list.
    fn columns(&self) -> [(&'static str, String); 6] {
        [
            ("seed", self.seed.to_string()),
            (
                "termination",
                format!("{:?}", self.termination).to_lowercase(),
            ),
            ("steps", self.steps.to_string()),
            ("cost", self.cost.to_string()),
            ("mean_planning_ms", format!("{:.4}", self.mean_planning_ms)),
            ("folder", self.folder.clone()),
        ]
    }
}

/// Runs the episode of `args.seed`, or with `--seeds` every episode of the set in
/// parallel (a progress bar over episodes), then writes and prints the set's summary.
fn run_set<E, C>(
    args: &RunJob,
    out: &Path,
    model: Option<&TrainedModel>,
    make: impl Fn(u64) -> Result<E> + Sync,
    task_config: &C,
    track: Option<serde_json::Value>,
    scene: impl Fn(&E) -> Scene + Sync,
) -> Result<()>
where
    E: Env + Send,
    C: serde::Serialize + Sync,
{
    // Everything is checked before the folder is touched: the first episode's env and
    // the MPPI settings (buffer sizes included).
    let probe = make(args.seeds.as_ref().map_or(args.seed, |s| s.0[0]))?;
    let name = probe.name();
    let config = mppi_config(args, &probe);
    // The planners that run at once: one per episode, as many episodes as threads.
    let at_once = args
        .seeds
        .as_ref()
        .map_or(1, |s| s.0.len().min(rayon::current_num_threads()));
    check_planning_memory(&config, &probe, at_once)?;
    args.method
        .policy(&probe, config.clone(), model)
        .with_context(|| format!("cannot plan with {}", args.method.name()))?;
    let budget = probe.step_budget();
    if let Some(late) = args.snapshots.iter().flatten().find(|&&s| s >= budget) {
        anyhow::bail!(
            "--snapshots {late}: an episode of {name} has steps 0 to {} (its step budget is {budget})",
            budget - 1
        );
    }
    let kind = if args.seeds.is_some() {
        FolderKind::RunSet
    } else {
        FolderKind::Run
    };
    let _claim = claim_folder(out, kind)?;
    // A run into an existing folder starts from an empty one (its summary, written
    // last, goes first): a killed run never leaves files of two runs, nor one that
    // looks finished.
    match &args.seeds {
        Some(Seeds(seeds)) => remove_old_set(out, seeds)?,
        None => remove_old_run(out)?,
    }
    let Some(Seeds(seeds)) = &args.seeds else {
        let outcome = run_one(
            args,
            out,
            model,
            args.seed,
            make(args.seed)?,
            task_config,
            track,
            &scene,
            true,
        )?;
        eprintln!(
            "{name}: {:?}, {} steps, cost {:.1}, {:.3} ms per planning step; wrote {}",
            outcome.termination,
            outcome.steps,
            outcome.cost,
            outcome.mean_planning_ms(),
            out.display()
        );
        return Ok(());
    };
    let bar = ProgressBar::new(seeds.len() as u64).with_style(
        ProgressStyle::with_template(&format!(
            "{name} {{bar:30}} {{pos}}/{{len}} episodes, {{elapsed}} (ETA {{eta}}) {{msg}}",
        ))
        .expect("valid template"),
    );
    let lines =
        PlainLines::new(name.to_string(), seeds.len(), "episodes").map(std::sync::Mutex::new);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let outcomes: Vec<(u64, EpisodeOutcome)> = seeds
        .par_iter()
        .map(|&seed| {
            let folder = out.join(format!("seed-{seed}"));
            let _claim = claim_episode_folder(&folder)?;
            remove_old_run(&folder)?;
            let env = make(seed)?;
            let outcome = run_one(
                args,
                &folder,
                model,
                seed,
                env,
                task_config,
                track.clone(),
                &scene,
                false,
            )
            .with_context(|| format!("episode {seed}"))?;
            bar.inc(1);
            let finished = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if let Some(lines) = &lines {
                lines
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .tick(finished, "");
            }
            Ok((seed, outcome))
        })
        .collect::<Result<_>>()?;
    bar.finish_and_clear();
    write_set_summary(out, name, config.samples, &outcomes, task_config, track)
}

/// A set's `summary.csv` (one row per episode) and `summary.json` (with the set's
/// success rates), and its table on stdout.
fn write_set_summary<C: serde::Serialize>(
    out: &Path,
    name: &str,
    samples: usize,
    outcomes: &[(u64, EpisodeOutcome)],
    task_config: &C,
    track: Option<serde_json::Value>,
) -> Result<()> {
    let summary = OutcomeSummary::of(outcomes.iter().map(|(_, o)| o));
    let rows: Vec<EpisodeRow> = outcomes
        .iter()
        .map(|(seed, o)| EpisodeRow {
            seed: *seed,
            termination: o.termination,
            steps: o.steps,
            cost: o.cost,
            mean_planning_ms: o.mean_planning_ms(),
            folder: format!("seed-{seed}"),
        })
        .collect();
    let mut csv = String::new();
    for (i, row) in rows.iter().enumerate() {
        let columns = row.columns();
        if i == 0 {
            let names: Vec<&str> = columns.iter().map(|c| c.0).collect();
            csv.push_str(&names.join(","));
            csv.push('\n');
        }
        let values: Vec<&str> = columns.iter().map(|c| c.1.as_str()).collect();
        csv.push_str(&values.join(","));
        csv.push('\n');
    }
    write_atomic(&out.join("summary.csv"), csv.as_bytes())?;
    let table = set_table(name, samples, outcomes.len(), &summary);
    write_json(
        &out.join("summary.json"),
        &serde_json::json!({
            "task": name,
            "samples": samples,
            "task_config": task_config,
            "track": track,
            "summary": summary,
            "episodes": rows,
        }),
    )?;
    print_stdout(&table)?;
    eprintln!(
        "wrote {} episode folders, summary.csv and summary.json to {}",
        rows.len(),
        out.display()
    );
    Ok(())
}

/// An episode's `trajectory.csv` (the state, control, cost and diagnostics of every
/// step) and `obstacles.csv` (every obstacle centre before each step and at the end).
fn write_episode_tables<E: Env>(out: &Path, env: &E, recorder: &Recorder) -> Result<()> {
    // trajectory.csv
    let mut csv = String::from("step");
    for name in env.state_names().iter().chain(env.control_names()) {
        csv.push(',');
        csv.push_str(name);
    }
    csv.push_str(",stage_cost,planning_ms,progress,min_sample_cost,mean_sample_cost,ess,collision_share,status\n");
    csv.push_str(&recorder.rows);
    write_atomic(&out.join("trajectory.csv"), csv.as_bytes())?;

    // obstacles.csv: every centre before each step and at the end.
    let mut obstacles_csv = String::from("step,obstacle,x_m,y_m,moving\n");
    let moving = env.obstacles().moving();
    for (step, centres) in recorder.obstacles.iter().enumerate() {
        for (i, c) in centres.iter().enumerate() {
            let _ = writeln!(
                obstacles_csv,
                "{step},{i},{},{},{}",
                c[0],
                c[1],
                u8::from(i < moving)
            );
        }
    }
    write_atomic(&out.join("obstacles.csv"), obstacles_csv.as_bytes())?;
    Ok(())
}

/// A run set's summaries, written last: until they are there, the set is unfinished.
const SET_SUMMARIES: [&str; 2] = ["summary.json", "summary.csv"];

/// The files a run writes, its summary (written last: until it is there, the folder
/// is an unfinished run) first.
const RUN_FILES: [&str; 6] = [
    "summary.json",
    "config.json",
    "trajectory.csv",
    "obstacles.csv",
    "picture.png",
    "picture.svg",
];

/// Removes `path`; one already gone is fine.
fn remove_if_there(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(e).with_context(|| format!("cannot remove {}", path.display()))
        }
        _ => Ok(()),
    }
}

/// Removes what an earlier run left in the run folder `out`, its summary first, before
/// anything new is written: a run killed at any point leaves an unfinished folder of
/// its own files only, never the old `config.json` (or picture) beside new files.
fn remove_old_run(out: &Path) -> Result<()> {
    RUN_FILES
        .iter()
        .try_for_each(|name| remove_if_there(&out.join(name)))
}

/// Removes what an earlier set left in the run-set folder `out` that this set of
/// `seeds` would not write again: its summaries first, then the episode folders of
/// seeds it does not have (a set made with other seeds), each claimed and emptied of
/// a run's files. One that holds anything else is an error naming it; the folders of
/// this set's seeds are made again by their episodes. So the folder never mixes the
/// episodes of two sets.
fn remove_old_set(out: &Path, seeds: &[u64]) -> Result<()> {
    SET_SUMMARIES
        .iter()
        .try_for_each(|name| remove_if_there(&out.join(name)))?;
    let keep: std::collections::HashSet<String> =
        seeds.iter().map(|s| format!("seed-{s}")).collect();
    let entries =
        std::fs::read_dir(out).with_context(|| format!("cannot read {}", out.display()))?;
    for entry in entries {
        let entry = entry.with_context(|| format!("cannot read {}", out.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let episode = name
            .strip_prefix("seed-")
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
        if !episode || keep.contains(&name) || !entry.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let folder = entry.path();
        {
            let _claim = claim_episode_folder(&folder)?;
            let listing = std::fs::read_dir(&folder)
                .with_context(|| format!("cannot read {}", folder.display()))?;
            let foreign = listing.flatten().map(|e| e.file_name()).find(|name| {
                name != FOLDER_MARKER && name != LOCK && !RUN_FILES.iter().any(|f| name == *f)
            });
            if let Some(name) = foreign {
                anyhow::bail!(
                    "{} is an episode folder of an earlier set with other seeds, and holds \
                     `{}`, which no run wrote: move it away to make the set {} again",
                    folder.display(),
                    name.to_string_lossy(),
                    out.display()
                );
            }
            remove_old_run(&folder)?;
            remove_if_there(&folder.join(FOLDER_MARKER))?;
        }
        remove_if_there(&folder.join(LOCK))?;
        std::fs::remove_dir(&folder)
            .with_context(|| format!("cannot remove {}", folder.display()))?;
    }
    Ok(())
}

/// The printed table of a set of episodes.
fn set_table(task: &str, samples: usize, n: usize, s: &OutcomeSummary) -> String {
    let rate = |r: &Rate| {
        format!(
            "{} / {} | {:.0}% ({:.0}–{:.0}%)",
            r.successes,
            r.n,
            100.0 * r.value(),
            100.0 * r.low,
            100.0 * r.high
        )
    };
    let mean = |m: &MeanCi, digits: usize| match (m.n, m.half_width.is_nan()) {
        (0, _) => "—".to_string(),
        (_, true) => format!("{:.*} (n = {})", digits, m.mean, m.n),
        _ => format!(
            "{:.*} ± {:.*} (n = {})",
            digits, m.mean, digits, m.half_width, m.n
        ),
    };
    format!(
        "{task}, K = {samples}, {n} episodes\n\n\
         | outcome | episodes | share (95% Wilson interval) |\n|---|---|---|\n\
         | success | {} |\n| collision | {} |\n| timeout | {} |\n\n\
         | of the successes | mean ± 95% t interval |\n|---|---|\n\
         | episode cost | {} |\n| steps | {} |\n\n\
         planning: {} ms per step (mean over episodes)\n",
        rate(&s.successes),
        rate(&s.collisions),
        rate(&s.timeouts),
        mean(&s.cost, 1),
        mean(&s.steps, 1),
        mean(&s.planning_ms, 3),
    )
}

/// Refuses `--samples` (with `--horizon`) whose planning buffers, for `at_once`
/// planners running together, need more than the machine's available memory: an error
/// naming `--samples`, the memory it needs and the largest K that fits, before any work
/// (the planner itself would refuse only once it is made). Planning buffers of a GiB or
/// more are said on stderr.
fn check_planning_memory<E: Env>(config: &MppiConfig, env: &E, at_once: usize) -> Result<()> {
    let (m, n) = (env.control_names().len(), env.state().len());
    let (k, h) = (config.samples, config.horizon);
    let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
    let planners = if at_once > 1 {
        format!(" for the {at_once} episodes planning at once")
    } else {
        String::new()
    };
    if let Some(short) = tmppi::memory_shortfall(config, m, n, at_once) {
        let Some(need) = short.need else {
            anyhow::bail!(
                "--samples {k}: K = {k} and H = {h} give planning buffers too large to count; \
                 give a smaller --samples or --horizon"
            );
        };
        let way_out = match (short.fits, at_once) {
            (0, _) => "give a smaller --horizon".to_string(),
            (fits, 1) => format!("give --samples {fits} or fewer"),
            (fits, _) => format!("give --samples {fits} or fewer (or fewer --threads)"),
        };
        anyhow::bail!(
            "--samples {k}: K = {k} with H = {h} needs {:.1} GiB of planning buffers{planners}, \
             but the machine has {:.1} GiB available; {way_out}",
            gib(need),
            gib(short.available),
        );
    }
    let bytes = tmppi::planning_memory(config, m, n)
        .and_then(|b| b.checked_mul(at_once as u64))
        .unwrap_or(0);
    if bytes >= 1 << 30 {
        eprintln!(
            "note: --samples {k}: K = {k} with H = {h} takes {:.1} GiB of planning buffers{planners}",
            gib(bytes)
        );
    }
    Ok(())
}

/// The task's MPPI settings with `--samples` and `--horizon` applied.
fn mppi_config<E: Env>(args: &RunJob, env: &E) -> MppiConfig {
    let defaults = env.default_mppi();
    MppiConfig {
        samples: args.samples.unwrap_or(defaults.samples),
        horizon: args.horizon.unwrap_or(defaults.horizon),
        ..defaults
    }
}

/// Runs the episode of `seed` in `env` with `args.method` (and `model`, for a learned
/// one) and writes its files to `out`; `show_steps` draws a progress bar over its steps.
#[allow(clippy::too_many_arguments)]
fn run_one<E: Env, C: serde::Serialize>(
    args: &RunJob,
    out: &Path,
    model: Option<&TrainedModel>,
    seed: u64,
    mut env: E,
    task_config: &C,
    track: Option<serde_json::Value>,
    scene: &impl Fn(&E) -> Scene,
    show_steps: bool,
) -> Result<EpisodeOutcome> {
    let config = mppi_config(args, &env);
    write_json(&out.join("config.json"), &(&config, task_config))?;

    let budget = env.step_budget();
    let snapshot_steps = args
        .snapshots
        .clone()
        .unwrap_or_else(|| (0..5).map(|i| i * budget / 5).collect());
    let mut recorder = Recorder::new(snapshot_steps);
    let bar = if show_steps {
        ProgressBar::new(budget as u64).with_style(
            ProgressStyle::with_template(&format!(
                "{} seed {seed} [{{bar:30}}] {{pos}}/{{len}} steps {{msg}}",
                env.name(),
            ))
            .expect("valid template"),
        )
    } else {
        ProgressBar::hidden()
    };
    let lines = show_steps
        .then(|| PlainLines::new(format!("{} seed {seed}", env.name()), budget, "steps"))
        .flatten();
    let mut progress = Progressbar { bar, lines };
    let initial_scene = scene(&env);
    let mut policy = args.method.policy(&env, config.clone(), model)?;
    policy.reset(seed);
    let outcome = run_episode(&mut env, &mut policy, &mut [&mut recorder, &mut progress])
        .context("the episode could not go on")?;

    write_episode_tables(out, &env, &recorder)?;
    let moving = env.obstacles().moving();

    // The picture.
    let trajectory: Vec<[Real; 2]> = recorder.states.iter().map(|x| env.position_of(x)).collect();
    let start = trajectory[0];
    let paths: Vec<Vec<[Real; 2]>> = (0..moving)
        .map(|i| recorder.obstacles.iter().map(|c| c[i]).collect())
        .collect();
    let title = format!(
        "{} seed {}, {} K = {}: {:?} after {} steps, cost {:.0}",
        env.name(),
        seed,
        args.method.name(),
        config.samples,
        outcome.termination,
        outcome.steps,
        outcome.cost
    );
    let scene = initial_scene
        .with_obstacles(recorder.obstacles[0].clone(), paths)
        .with_start(start)
        .with_trajectory(trajectory)
        .with_snapshots(std::mem::take(&mut recorder.snapshots))
        .with_title(title);
    draw_scene(&scene, &out.join("picture"))?;

    let max_planning_ms = outcome.planning_ms.iter().cloned().fold(0.0, f64::max);
    let summary = Summary {
        task: env.name(),
        seed,
        method: args.method.name(),
        model: model.map(|m| m.dir.display().to_string()),
        mppi: &config,
        task_config,
        track,
        termination: outcome.termination,
        success: outcome.success(),
        collision: outcome.collision(),
        steps: outcome.steps,
        cost: outcome.cost,
        mean_planning_ms: outcome.mean_planning_ms(),
        max_planning_ms,
        files: vec![
            "config.json",
            "trajectory.csv",
            "obstacles.csv",
            "picture.png",
            "picture.svg",
            "summary.json",
        ],
    };
    write_json(&out.join("summary.json"), &summary)?;
    Ok(outcome)
}
