//! `tmppi eval`: MPPI against TransformerMPPI and the learned variants on held-out maps,
//! the CSVs, the study's pictures and a report.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use tmppi::Real;
use tmppi_envs::episode::Env;
use tmppi_envs::task::TaskVisitor;
use tmppi_learn::eval::{
    EpisodeResult, EvalSettings, Evaluation, Models, SettingSummary, check_inputs, evaluate,
};
use tmppi_learn::method::Method;
use tmppi_learn::profile::Profile;
use tmppi_learn::stats::{MeanCi, Paired, Rate};
use tmppi_learn::train::TrainedModel;

use crate::charts::{
    BarSeries, BoxSeries, FrontSeries, Labels, LineSeriesData, bars, boxes, front as front_chart,
    lines,
};
use crate::files::{write_atomic, write_json};
use crate::plot::{Scene, draw_scene};
use crate::{Task, check_counts};
use tmppi_learn::files::{
    FolderKind, FolderState, claim_folder, finished_state, mark_finished, mark_unfinished,
};

/// `tmppi eval` as a job: every method on the same held-out maps of a task, the
/// compute-matched baselines, the CSVs, pictures and report. Plain data (see
/// [`crate::jobs`]); [`EvalJob::run`] resolves the profile and runs it on the registered
/// task, [`EvalJob::run_task`] on a task of the caller's own.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalJob {
    /// The task.
    #[arg(long, value_parser = crate::parse_task)]
    pub task: Task,
    /// The study's model folder (from `tmppi train` on a dataset without a teacher).
    #[arg(long)]
    pub model: PathBuf,
    /// The teacher's model folder (from `tmppi train` on a dataset collected with
    /// `--teacher`); adds the Teacher-TMPPI methods.
    #[arg(long)]
    pub teacher_model: Option<PathBuf>,
    /// `quick`, `paper`, or a profile TOML file: sample counts, moving obstacles,
    /// episodes.
    #[arg(long, default_value = "quick")]
    pub profile: String,
    /// Episodes (held-out maps) per setting (default: the profile's).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub episodes: Option<usize>,
    /// Sample counts to sweep, comma-separated (default: the profile's).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub samples: Option<Vec<usize>>,
    /// Numbers of moving obstacles to sweep, comma-separated (default: the profile's).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = crate::parse_count)]
    pub moving: Option<Vec<usize>>,
    /// Racing: evaluate on this track CSV (`x_m,y_m,w_tr_right_m,w_tr_left_m`), on a map
    /// fitted to it, instead of the built-in track; repeat it for a set (map i on track
    /// i mod n).
    #[arg(long)]
    pub track: Vec<PathBuf>,
    /// Racing: scale a single track file by this factor (default: the smallest scale at
    /// which its tightest corner fits the lane, printed).
    #[arg(long, requires = "track")]
    pub track_scale: Option<f32>,
    /// The first held-out map's seed (default 1000000): the maps are S, S + 1, …; they
    /// must not reach the training maps (100000 to 999999).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_seed)]
    pub first_seed: Option<u64>,
    /// Output folder (default: runs/eval-TASK-PROFILE).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl Default for EvalJob {
    fn default() -> Self {
        Self {
            task: Task::Nav2d,
            model: PathBuf::new(),
            teacher_model: None,
            profile: "quick".into(),
            episodes: None,
            samples: None,
            moving: None,
            track: Vec::new(),
            track_scale: None,
            first_seed: None,
            out: None,
        }
    }
}

impl EvalJob {
    /// The evaluation settings of `task` in `profile` with this job's overrides.
    pub fn settings(&self, profile: &Profile, task: &str) -> Result<EvalSettings> {
        check_counts(&[("episodes", self.episodes)])?;
        let positive = |name, list: &Option<Vec<usize>>| -> Result<()> {
            match list {
                Some(l) if l.is_empty() || (name == "samples" && l.contains(&0)) => {
                    anyhow::bail!(
                        "{name}: give at least one count{}",
                        if name == "samples" {
                            ", none of them 0"
                        } else {
                            ""
                        }
                    )
                }
                _ => Ok(()),
            }
        };
        positive("samples", &self.samples)?;
        positive("moving", &self.moving)?;
        let mut s = profile.task(task)?.eval.clone();
        if let Some(e) = self.episodes {
            s.episodes = e;
        }
        if let Some(k) = &self.samples {
            s.samples = k.clone();
        }
        if let Some(m) = &self.moving {
            s.moving_obstacles = m.clone();
        }
        if let Some(seed) = self.first_seed {
            s.first_seed = seed;
        }
        // The overrides are checked now, before any model is read.
        s.validate()?;
        Ok(s)
    }

    /// Evaluates on the registered task `self.task`, with the profile `self.profile`
    /// names; returns the evaluation folder.
    pub fn run(&self) -> Result<PathBuf> {
        self.run_with(&Profile::resolve(&self.profile)?)
    }

    /// [`EvalJob::run`] with a profile already resolved.
    pub fn run_with(&self, profile: &Profile) -> Result<PathBuf> {
        let options = tmppi_envs::task::given(crate::track_options(&self.track, self.track_scale));
        self.task
            .visit(&options, EvalVisitor { job: self, profile })?
    }

    /// Evaluates on `task`, any [`tmppi_envs::task::Task`] (`self.task`, `track` and
    /// `track_scale` are not read: the task is given), with its settings from `profile`
    /// (its section named after the task); returns the evaluation folder, into which it
    /// writes everything.
    pub fn run_task<T: tmppi_envs::task::Task>(
        &self,
        task: T,
        profile: &Profile,
    ) -> Result<PathBuf> {
        let name = task.name();
        let description = task.describe();
        crate::note_tracks(&description);
        let settings = self.settings(profile, name)?;
        let out = self
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("runs/eval-{name}-{}", profile.name)));
        let load = |dir: &Path| -> Result<TrainedModel> {
            let model = TrainedModel::load(dir)
                .with_context(|| format!("cannot load the model {}", dir.display()))?;
            model.check_task(name, &description)?;
            Ok(model)
        };
        let study = load(&self.model)?;
        let teacher = self.teacher_model.as_deref().map(load).transpose()?;
        let models = Models {
            study: &study,
            teacher: teacher.as_ref(),
        };
        // What the folder's finished record must match, each input by its content: the
        // task's description (a track file's or programs' SHA-256 among it), the
        // settings, and the models (their cards, which hold their files' SHA-256).
        let request = serde_json::json!({
            "task": name,
            "task_config": &description,
            "settings": &settings,
            "model": study.config_sha256,
            "teacher_model": teacher.as_ref().map(|t| &t.config_sha256),
        });
        let bar = ProgressBar::new(0).with_style(
            ProgressStyle::with_template(&format!(
                "eval {name} [{{bar:30}}] {{pos}}/{{len}} episodes ({{elapsed}}, ETA {{eta}})",
            ))
            .expect("valid template"),
        );
        let show = |done: usize, total: usize| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        };
        let started = std::time::Instant::now();
        let make = |seed, moving| task.episode(seed, moving);
        let env = make(settings.first_seed, 0)?;
        let mppi = env.default_mppi();
        // Everything is checked before the folder is touched.
        check_inputs(&settings, &mppi, &models, &make)?;
        let _claim = claim_folder(&out, FolderKind::Evaluation)?;
        if finished_state(&out, &request)? == FolderState::Done {
            eprintln!(
                "{name}: already done: {} holds this evaluation, every file verified",
                out.display()
            );
            return Ok(out);
        }
        mark_unfinished(&out)?;
        let evaluation = evaluate(&settings, &mppi, &models, make, &show)?;
        let scene = Scene::of_map(&task.map(), env.obstacles().radius())
            .with_obstacles(env.obstacles().centres().to_vec(), Vec::new());
        bar.finish();
        let seconds = started.elapsed().as_secs_f64();
        write_json(&out.join("settings.json"), &settings)?;
        let mut files = write_outputs(name, &models, &evaluation, scene, &out, seconds)?;
        files.push("settings.json".into());
        mark_finished(&out, &request, &files)?;
        eprintln!(
            "{name}: {} episodes in {seconds:.0} s; report in {}",
            evaluation.episodes.len(),
            out.join("report.md").display()
        );
        Ok(out)
    }
}

/// [`EvalJob::run_task`] for a registered task.
struct EvalVisitor<'a> {
    job: &'a EvalJob,
    profile: &'a Profile,
}

impl TaskVisitor for EvalVisitor<'_> {
    type Output = Result<PathBuf>;

    fn visit<T: tmppi_envs::task::Task>(self, task: T) -> Result<PathBuf> {
        self.job.run_task(task, self.profile)
    }
}

fn fmt_ci(m: &MeanCi, digits: usize) -> String {
    if m.n == 0 {
        "—".into()
    } else if m.half_width.is_nan() {
        format!("{:.*} (n = 1)", digits, m.mean)
    } else {
        format!(
            "{:.*} ± {:.*} (n = {})",
            digits, m.mean, digits, m.half_width, m.n
        )
    }
}

fn fmt_rate(r: &Rate) -> String {
    format!(
        "{}/{} ({:.0}%, CI {:.0}–{:.0}%)",
        r.successes,
        r.n,
        100.0 * r.value(),
        100.0 * r.low,
        100.0 * r.high
    )
}

fn fmt_paired(p: &Paired, digits: usize) -> String {
    let d = &p.difference;
    if d.n == 0 {
        return "no episode where both succeeded".into();
    }
    format!(
        "{:+.*} ± {} over {} pairs ({:.*} vs {:.*}): {}",
        digits,
        d.mean,
        if d.half_width.is_nan() {
            "?".to_string()
        } else {
            format!("{:.*}", digits, d.half_width)
        },
        d.n,
        digits,
        p.mean_a,
        digits,
        p.mean_b,
        p.verdict()
    )
}

/// The CSV files of an evaluation ([`write_csvs`]).
const CSV_FILES: [&str; 9] = [
    "front.csv",
    "episodes.csv",
    "by_samples.csv",
    "by_moving.csv",
    "paired.csv",
    "per_episode.csv",
    "predicted_vs_mppi.csv",
    "predicted_input.csv",
    "trajectories.csv",
];

/// Writes everything an evaluation produced: the CSVs, the pictures, the report;
/// returns the names of the files written.
fn write_outputs(
    task: &str,
    models: &Models<'_>,
    ev: &Evaluation,
    scene: Scene,
    out: &Path,
    seconds: f64,
) -> Result<Vec<String>> {
    write_csvs(ev, out)?;
    let figures = draw_figures(task, ev, scene, out)?;
    write_report(task, models, ev, &figures, out, seconds)?;
    let mut files: Vec<String> = CSV_FILES.iter().map(|f| f.to_string()).collect();
    for figure in &figures {
        files.push(figure.file.clone());
        files.push(figure.file.replace(".png", ".svg"));
    }
    files.push("report.md".into());
    // The equal-wall-clock comparison in numbers, for scripts (the report's verdict).
    let verdict = serde_json::json!({
        "compute_match": ev.compute_match,
        "verdict": ev.verdict(),
    });
    write_json(&out.join("verdict.json"), &verdict)?;
    files.push("verdict.json".into());
    Ok(files)
}

/// The sample counts of the sweep, sorted, each once.
fn sweep_samples(s: &EvalSettings) -> Vec<usize> {
    let mut samples = s.samples.clone();
    samples.sort_unstable();
    samples.dedup();
    samples
}

/// The settings of the two sweeps: (K, 0) for every K, then (smallest K, n) for every
/// number of moving obstacles but 0.
fn sweep_settings(s: &EvalSettings) -> Vec<(usize, usize)> {
    let smallest = s.smallest_samples();
    sweep_samples(s)
        .into_iter()
        .map(|k| (k, 0))
        .chain(
            s.moving_obstacles
                .iter()
                .filter(|&&n| n != 0)
                .map(|&n| (smallest, n)),
        )
        .collect()
}

/// Serialises a number with a fixed number of decimals (the CSVs' precisions).
macro_rules! fixed {
    ($name:ident, $digits:literal) => {
        fn $name<S: serde::Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
            s.collect_str(&format_args!("{x:.*}", $digits))
        }
    };
}
fixed!(fixed2, 2);
fixed!(fixed3, 3);
fixed!(fixed4, 4);

/// Serialises a control or coordinate as Rust prints it (shortest round-trip form).
fn shortest<S: serde::Serializer>(x: &Real, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(x)
}

/// A row of episodes.csv: one episode.
#[derive(serde::Serialize)]
struct EpisodeRow<'a> {
    seed: u64,
    episode: usize,
    method: &'a str,
    samples: usize,
    moving_obstacles: usize,
    success: bool,
    collision: bool,
    steps: usize,
    #[serde(serialize_with = "fixed3")]
    cost: f64,
    #[serde(serialize_with = "fixed4")]
    inference_ms: f64,
    #[serde(serialize_with = "fixed4")]
    mppi_ms: f64,
    rejected_proposals: usize,
    planner_samples: usize,
    seeded_previous: usize,
    seeded_shifted: usize,
    seeded_learned: usize,
}

/// A row of by_samples.csv and by_moving.csv: one method in one setting.
#[derive(serde::Serialize)]
struct SummaryRow<'a> {
    method: &'a str,
    samples: usize,
    moving_obstacles: usize,
    episodes: usize,
    successes: usize,
    #[serde(serialize_with = "fixed4")]
    success_rate: f64,
    #[serde(serialize_with = "fixed4")]
    success_ci_low: f64,
    #[serde(serialize_with = "fixed4")]
    success_ci_high: f64,
    collisions: usize,
    #[serde(serialize_with = "fixed3")]
    mean_cost: f64,
    #[serde(serialize_with = "fixed3")]
    cost_ci_half: f64,
    cost_n: usize,
    #[serde(serialize_with = "fixed2")]
    mean_steps: f64,
    #[serde(serialize_with = "fixed2")]
    steps_ci_half: f64,
    #[serde(serialize_with = "fixed4")]
    inference_ms: f64,
    #[serde(serialize_with = "fixed4")]
    mppi_ms: f64,
    rejected_proposals: usize,
    #[serde(serialize_with = "fixed4")]
    learned_share: f64,
}

impl<'a> SummaryRow<'a> {
    fn of(m: Method, samples: usize, moving_obstacles: usize, x: &SettingSummary) -> Self {
        SummaryRow {
            method: m.name(),
            samples,
            moving_obstacles,
            episodes: x.rate.n,
            successes: x.rate.successes,
            success_rate: x.rate.value(),
            success_ci_low: x.rate.low,
            success_ci_high: x.rate.high,
            collisions: x.collisions,
            mean_cost: x.cost.mean,
            cost_ci_half: x.cost.half_width,
            cost_n: x.cost.n,
            mean_steps: x.steps.mean,
            steps_ci_half: x.steps.half_width,
            inference_ms: x.inference_ms,
            mppi_ms: x.mppi_ms,
            rejected_proposals: x.rejected,
            learned_share: x.learned_share,
        }
    }
}

/// A row of paired.csv: a method − MPPI over the episodes where both succeeded.
#[derive(serde::Serialize)]
struct PairedRow<'a> {
    samples: usize,
    moving_obstacles: usize,
    method: &'a str,
    quantity: &'a str,
    pairs: usize,
    #[serde(serialize_with = "fixed3")]
    mean_method: f64,
    #[serde(serialize_with = "fixed3")]
    mean_mppi: f64,
    #[serde(serialize_with = "fixed3")]
    difference: f64,
    #[serde(serialize_with = "fixed3")]
    ci_half: f64,
    verdict: &'a str,
}

/// A row of per_episode.csv (the smallest K).
#[derive(serde::Serialize)]
struct PerEpisodeRow<'a> {
    episode: usize,
    method: &'a str,
    success: bool,
    steps: usize,
    #[serde(serialize_with = "fixed3")]
    cost: f64,
}

/// A row of predicted_vs_mppi.csv.
#[derive(serde::Serialize)]
struct PredictedRow {
    horizon_step: usize,
    control: usize,
    #[serde(serialize_with = "shortest")]
    predicted: Real,
    #[serde(serialize_with = "shortest")]
    mppi: Real,
}

/// A row of predicted_input.csv: the model's input window of predicted_vs_mppi.csv.
#[derive(serde::Serialize)]
struct InputRow {
    history_step: usize,
    feature: usize,
    #[serde(serialize_with = "shortest")]
    value: Real,
}

/// A row of trajectories.csv.
#[derive(serde::Serialize)]
struct TrajectoryRow<'a> {
    method: &'a str,
    step: usize,
    #[serde(serialize_with = "shortest")]
    x_m: Real,
    #[serde(serialize_with = "shortest")]
    y_m: Real,
}

/// A number read off an episode.
type Quantity = fn(&EpisodeResult) -> f64;

/// The quantities the paired comparisons compare.
const PAIRED_QUANTITIES: [(&str, Quantity); 2] =
    [("cost", |r| r.cost), ("steps", |r| r.steps as f64)];

/// A row of `front.csv`.
#[derive(serde::Serialize)]
struct FrontRow {
    method: &'static str,
    samples: usize,
    ms_per_step: f64,
    /// The fastest and the slowest of the timing rounds whose median `ms_per_step` is.
    fastest_round_ms: f64,
    slowest_round_ms: f64,
    episodes: usize,
    successes: usize,
    mean_cost: f64,
    cost_ci_half: f64,
}

/// Writes `rows` as the CSV file `out/name`, the header from the row type's fields.
fn write_rows<T: serde::Serialize>(
    out: &Path,
    name: &str,
    rows: impl IntoIterator<Item = T>,
) -> Result<()> {
    let mut csv = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    for row in rows {
        csv.serialize(row)?;
    }
    let bytes = csv.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
    write_atomic(&out.join(name), &bytes)?;
    Ok(())
}

/// episodes.csv, by_samples.csv, by_moving.csv, paired.csv, per_episode.csv,
/// Every method against MPPI at each setting of the sweeps, paired over the maps, for
/// each quantity of [`PAIRED_QUANTITIES`] (`paired.csv`).
fn paired_rows(ev: &Evaluation) -> Vec<PairedRow<'_>> {
    let s = &ev.settings;
    let mut paired = Vec::new();
    for (k, n) in sweep_settings(s) {
        for m in ev
            .methods_in(k, n)
            .into_iter()
            .filter(|&m| m != Method::Mppi)
        {
            for (quantity, value) in PAIRED_QUANTITIES {
                let p = ev.paired(m, Method::Mppi, k, n, value);
                paired.push(PairedRow {
                    samples: k,
                    moving_obstacles: n,
                    method: m.name(),
                    quantity,
                    pairs: p.difference.n,
                    mean_method: p.mean_a,
                    mean_mppi: p.mean_b,
                    difference: p.difference.mean,
                    ci_half: p.difference.half_width,
                    verdict: p.verdict(),
                });
            }
        }
    }
    paired
}

/// The learned model's plan against MPPI's on one recorded example
/// (`predicted_vs_mppi.csv`), and the window it was given (`predicted_input.csv`).
fn write_prediction(ev: &Evaluation, out: &Path) -> Result<()> {
    let mdim = ev.control_dim;
    write_rows(
        out,
        "predicted_vs_mppi.csv",
        ev.predicted
            .iter()
            .zip(&ev.mppi_plan)
            .enumerate()
            .map(|(i, (&predicted, &mppi))| PredictedRow {
                horizon_step: i / mdim,
                control: i % mdim,
                predicted,
                mppi,
            }),
    )?;
    write_rows(
        out,
        "predicted_input.csv",
        ev.predicted_input
            .iter()
            .enumerate()
            .map(|(i, &value)| InputRow {
                history_step: i / ev.feature_dim,
                feature: i % ev.feature_dim,
                value,
            }),
    )?;
    Ok(())
}

/// predicted_vs_mppi.csv, trajectories.csv and front.csv, each row type serialised.
fn write_csvs(ev: &Evaluation, out: &Path) -> Result<()> {
    let s = &ev.settings;
    let smallest = s.smallest_samples();
    write_rows(
        out,
        "front.csv",
        ev.front().iter().map(|p| FrontRow {
            method: p.method.name(),
            samples: p.samples,
            ms_per_step: p.ms,
            fastest_round_ms: p.spread_ms[0],
            slowest_round_ms: p.spread_ms[1],
            episodes: p.summary.rate.n,
            successes: p.summary.rate.successes,
            mean_cost: p.summary.cost.mean,
            cost_ci_half: p.summary.cost.half_width,
        }),
    )?;
    write_rows(
        out,
        "episodes.csv",
        ev.episodes.iter().map(|r| EpisodeRow {
            seed: r.seed,
            episode: r.episode,
            method: r.method.name(),
            samples: r.samples,
            moving_obstacles: r.moving_obstacles,
            success: r.success,
            collision: r.collision,
            steps: r.steps,
            cost: r.cost,
            inference_ms: r.inference_ms,
            mppi_ms: r.mppi_ms,
            rejected_proposals: r.rejected_proposals,
            planner_samples: r.planner_samples,
            seeded_previous: r.seeded_previous,
            seeded_shifted: r.seeded_shifted,
            seeded_learned: r.seeded_learned,
        }),
    )?;
    let summaries = |settings: Vec<(usize, usize)>| {
        let mut rows = Vec::new();
        for &m in &ev.methods {
            for &(k, n) in &settings {
                if !ev.select(m, k, n).is_empty() {
                    rows.push(SummaryRow::of(m, k, n, &ev.summary(m, k, n)));
                }
            }
        }
        rows
    };
    let by_samples = sweep_samples(s).into_iter().map(|k| (k, 0)).collect();
    write_rows(out, "by_samples.csv", summaries(by_samples))?;
    let by_moving = s.moving_obstacles.iter().map(|&n| (smallest, n)).collect();
    write_rows(out, "by_moving.csv", summaries(by_moving))?;

    write_rows(out, "paired.csv", paired_rows(ev))?;

    let mut per = Vec::new();
    for &m in &ev.methods {
        for r in ev.select(m, smallest, 0) {
            per.push(PerEpisodeRow {
                episode: r.episode,
                method: m.name(),
                success: r.success,
                steps: r.steps,
                cost: r.cost,
            });
        }
    }
    write_rows(out, "per_episode.csv", per)?;

    write_prediction(ev, out)?;
    write_rows(
        out,
        "trajectories.csv",
        ev.trajectories.iter().flat_map(|(m, path)| {
            path.iter().enumerate().map(|(step, p)| TrajectoryRow {
                method: m.name(),
                step,
                x_m: p[0],
                y_m: p[1],
            })
        }),
    )
}

/// A figure the evaluation drew: its file (PNG; an SVG lies beside it) and caption.
struct Figure {
    file: String,
    caption: String,
}

/// A function that records a figure (its stem and caption) and gives the path to draw
/// it at.
type Drawn<'a> = dyn FnMut(&str, &str) -> PathBuf + 'a;

/// The study's pictures, PNG and SVG, for every method; returns what was drawn.
fn draw_figures(task: &str, ev: &Evaluation, scene: Scene, out: &Path) -> Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let mut drawn = |stem: &str, caption: &str| {
        figures.push(Figure {
            file: format!("{stem}.png"),
            caption: caption.into(),
        });
        out.join(stem)
    };
    let t = task;
    draw_front_figures(t, ev, &mut drawn)?;
    draw_sample_figures(t, ev, &mut drawn)?;
    draw_episode_figures(t, ev, &mut drawn)?;
    draw_moving_figures(t, ev, &mut drawn)?;
    draw_example_figures(task, ev, scene, &mut drawn)?;
    Ok(figures)
}

/// Cost and success against the time per step: MPPI's and MPPI+shift's fronts as
/// lines, every learned variant at every K as labelled points.
fn draw_front_figures(t: &str, ev: &Evaluation, drawn: &mut Drawn<'_>) -> Result<()> {
    let front = ev.front();
    let series = |value: fn(&tmppi_learn::eval::FrontPoint) -> f64| -> Vec<FrontSeries> {
        ev.methods
            .iter()
            .map(|&m| FrontSeries {
                name: m.name().into(),
                points: front
                    .iter()
                    .filter(|p| p.method == m && value(p).is_finite())
                    .map(|p| (p.ms, value(p), p.samples))
                    .collect(),
                line: matches!(m, Method::Mppi | Method::MppiShift),
            })
            .filter(|s| !s.points.is_empty())
            .collect()
    };
    for (stem, caption, y, value) in [
        (
            "front_cost",
            "Cost against time per step (no moving obstacles; labels are K)",
            "mean episode cost (successful episodes)",
            (|p| p.summary.cost.mean) as fn(&tmppi_learn::eval::FrontPoint) -> f64,
        ),
        (
            "front_success",
            "Success against time per step (no moving obstacles; labels are K)",
            "success rate",
            |p| p.summary.rate.value(),
        ),
    ] {
        let title = format!("{t}: {caption}");
        front_chart(
            &drawn(stem, caption),
            &Labels {
                title: &title,
                x: "ms per step (one thread, log scale)",
                y,
            },
            &series(value),
        )?;
    }
    Ok(())
}

/// Cost (box plot and bars) and steps (bars) against K.
fn draw_sample_figures(t: &str, ev: &Evaluation, drawn: &mut Drawn<'_>) -> Result<()> {
    let samples = sweep_samples(&ev.settings);
    let swept = ev.swept_methods();
    let cats: Vec<String> = samples.iter().map(|k| k.to_string()).collect();
    let bar_series = |value: fn(&SettingSummary) -> &MeanCi| -> Vec<BarSeries> {
        swept
            .iter()
            .map(|&m| BarSeries {
                name: m.name().into(),
                values: samples
                    .iter()
                    .map(|&k| {
                        let x = ev.summary(m, k, 0);
                        let v = value(&x);
                        (v.n > 0).then_some((v.mean, v.half_width))
                    })
                    .collect(),
            })
            .collect()
    };
    let stem = drawn(
        "cost_vs_samples_box",
        "Cost of successful episodes against K (box plot)",
    );
    let box_series: Vec<BoxSeries> = swept
        .iter()
        .map(|&m| BoxSeries {
            name: m.name().into(),
            values: samples
                .iter()
                .map(|&k| {
                    ev.select(m, k, 0)
                        .iter()
                        .filter(|r| r.success)
                        .map(|r| r.cost)
                        .collect()
                })
                .collect(),
        })
        .collect();
    boxes(
        &stem,
        &Labels {
            title: &format!("{t}: cost of successful episodes"),
            x: "samples K",
            y: "episode cost",
        },
        &cats,
        &box_series,
    )?;
    for (stem, caption, title, y, value) in [
        (
            "cost_vs_samples_bars",
            "Average cost of successful episodes against K",
            "average cost of successful episodes (95% CI)",
            "episode cost",
            (|x: &SettingSummary| &x.cost) as fn(&SettingSummary) -> &MeanCi,
        ),
        (
            "steps_vs_samples_bars",
            "Average steps of successful episodes against K",
            "average steps of successful episodes (95% CI)",
            "steps",
            |x| &x.steps,
        ),
    ] {
        let stem = drawn(stem, caption);
        bars(
            &stem,
            &Labels {
                title: &format!("{t}: {title}"),
                x: "samples K",
                y,
            },
            &cats,
            &bar_series(value),
        )?;
    }
    Ok(())
}

/// Cost and steps per episode at the smallest K.
fn draw_episode_figures(t: &str, ev: &Evaluation, drawn: &mut Drawn<'_>) -> Result<()> {
    let smallest = ev.settings.smallest_samples();
    for (stem, caption, what, value) in [
        (
            "cost_per_episode",
            "Cost per episode at the smallest K",
            "episode cost",
            (|r: &EpisodeResult| r.cost) as fn(&EpisodeResult) -> f64,
        ),
        (
            "steps_per_episode",
            "Steps per episode at the smallest K",
            "steps",
            |r| r.steps as f64,
        ),
    ] {
        let series: Vec<LineSeriesData> = ev
            .methods
            .iter()
            .map(|&m| {
                let runs = ev.select(m, smallest, 0);
                LineSeriesData {
                    name: m.name().into(),
                    points: runs.iter().map(|r| (r.episode as f64, value(r))).collect(),
                    marked: runs
                        .iter()
                        .filter(|r| !r.success)
                        .map(|r| (r.episode as f64, value(r)))
                        .collect(),
                }
            })
            .collect();
        lines(
            &drawn(stem, caption),
            &Labels {
                title: &format!("{t}: {what} per episode at K = {smallest} (× = failed)"),
                x: "episode",
                y: what,
            },
            &series,
        )?;
    }
    Ok(())
}

/// Cost and success against the number of moving obstacles at the smallest K.
fn draw_moving_figures(t: &str, ev: &Evaluation, drawn: &mut Drawn<'_>) -> Result<()> {
    let (s, smallest) = (&ev.settings, ev.settings.smallest_samples());
    let swept = ev.swept_methods();
    for (stem, caption, title, y, value) in [
        (
            "cost_vs_moving_obstacles",
            "Average cost against the number of moving obstacles",
            "average cost of successful episodes",
            "episode cost",
            (|x: &SettingSummary| (x.cost.n > 0).then_some(x.cost.mean))
                as fn(&SettingSummary) -> Option<f64>,
        ),
        (
            "success_vs_moving_obstacles",
            "Success rate against the number of moving obstacles",
            "success rate",
            "successes / episodes",
            |x| Some(x.rate.value()),
        ),
    ] {
        let series: Vec<LineSeriesData> = swept
            .iter()
            .map(|&m| LineSeriesData {
                name: m.name().into(),
                points: s
                    .moving_obstacles
                    .iter()
                    .filter_map(|&n| value(&ev.summary(m, smallest, n)).map(|v| (n as f64, v)))
                    .collect(),
                marked: Vec::new(),
            })
            .collect();
        lines(
            &drawn(stem, caption),
            &Labels {
                title: &format!("{t}: {title} at K = {smallest}"),
                x: "moving obstacles",
                y,
            },
            &series,
        )?;
    }
    Ok(())
}

/// The held-out example (predicted against MPPI's controls) and the methods' paths on
/// the first evaluation map; `drawn(stem, caption)` records each and gives its path.
fn draw_example_figures(
    task: &str,
    ev: &Evaluation,
    scene: Scene,
    drawn: &mut Drawn<'_>,
) -> Result<()> {
    let t = task;
    let smallest = ev.settings.smallest_samples();
    let mdim = ev.control_dim;
    for d in 0..mdim {
        let name = ["first control", "second control", "third control"]
            .get(d)
            .copied()
            .unwrap_or("control");
        let pick = |v: &[Real]| -> Vec<(f64, f64)> {
            v.chunks_exact(mdim)
                .enumerate()
                .map(|(i, u)| (i as f64, u[d] as f64))
                .collect()
        };
        lines(
            &drawn(
                &format!("predicted_vs_mppi_u{d}"),
                &format!("Predicted against MPPI controls, {name}"),
            ),
            &Labels {
                title: &format!(
                    "{t}: {name} over the horizon, held-out map, step {}",
                    ev.predicted_step
                ),
                x: "horizon step",
                y: name,
            },
            &[
                LineSeriesData {
                    name: "MPPI plan".into(),
                    points: pick(&ev.mppi_plan),
                    marked: Vec::new(),
                },
                LineSeriesData {
                    name: format!("prediction of the {}'s model", ev.predicted_by),
                    points: pick(&ev.predicted),
                    marked: Vec::new(),
                },
            ],
        )?;
    }
    let mut map = scene.with_title(format!(
        "{t}: the methods on evaluation map 0, K = {smallest}"
    ));
    if let Some((_, path)) = ev.trajectories.first() {
        map = map.with_start(path[0]);
    }
    for (m, path) in &ev.trajectories {
        map = map.with_path(m.name().into(), path.clone());
    }
    draw_scene(
        &map,
        &drawn("trajectories", "The methods on one held-out map"),
    )?;
    Ok(())
}

/// One section of the report: per setting and method the outcomes, then the paired
/// comparisons with MPPI.
fn report_table(r: &mut String, ev: &Evaluation, title: &str, rows: &[(usize, usize)]) {
    let _ = writeln!(r, "## {title}\n");
    let _ = writeln!(
        r,
        "| K | moving | method | success | collisions | cost (successful) | steps (successful) | inference ms/step | MPPI ms/step | rejected proposals | seeded by the learned plan |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|---|---|");
    for &(k, n) in rows {
        for m in ev.methods_in(k, n) {
            let x = ev.summary(m, k, n);
            let _ = writeln!(
                r,
                "| {k} | {n} | {} | {} | {} | {} | {} | {:.3} | {:.3} | {} | {:.0}% |",
                m.name(),
                fmt_rate(&x.rate),
                x.collisions,
                fmt_ci(&x.cost, 1),
                fmt_ci(&x.steps, 1),
                x.inference_ms,
                x.mppi_ms,
                x.rejected,
                100.0 * x.learned_share
            );
        }
    }
    let _ = writeln!(r, "\nPaired, method − MPPI:\n");
    let _ = writeln!(r, "| K | moving | method | cost | steps |");
    let _ = writeln!(r, "|---|---|---|---|---|");
    for &(k, n) in rows {
        for m in ev
            .methods_in(k, n)
            .into_iter()
            .filter(|&m| m != Method::Mppi)
        {
            let [c, st] = PAIRED_QUANTITIES.map(|(_, f)| ev.paired(m, Method::Mppi, k, n, f));
            let _ = writeln!(
                r,
                "| {k} | {n} | {} | {} | {} |",
                m.name(),
                fmt_paired(&c, 1),
                fmt_paired(&st, 1)
            );
        }
    }
    let _ = writeln!(r);
}

/// The warning when a learned method's proposals were rejected.
fn report_rejections(r: &mut String, ev: &Evaluation) {
    for &m in ev.methods.iter().filter(|m| m.learned().is_some()) {
        let runs: Vec<&EpisodeResult> = ev.episodes.iter().filter(|x| x.method == m).collect();
        let proposals: usize = runs.iter().map(|x| x.steps).sum();
        let rejected: usize = runs.iter().map(|x| x.rejected_proposals).sum();
        if rejected == 0 {
            continue;
        }
        let most = 2 * rejected > proposals;
        let _ = writeln!(
            r,
            "**{}: {rejected} of {}'s {proposals} proposals ({:.1}%) were not finite and were replaced by MPPI's previous plan{}.**\n",
            if most { "Warning" } else { "Note" },
            m.name(),
            100.0 * rejected as f64 / proposals.max(1) as f64,
            if most {
                ": most of its steps ran plain MPPI, so its rows below are MPPI's"
            } else {
                ""
            }
        );
    }
}

/// The plain verdicts at the smallest K: each method against MPPI there, and how much of
/// MPPI's own cost gap between the smallest and the largest K it closes.
fn report_verdicts(r: &mut String, ev: &Evaluation) {
    let s = &ev.settings;
    let (small, large) = (s.smallest_samples(), *sweep_samples(s).last().unwrap_or(&1));
    let _ = writeln!(r, "## Summary: every method against MPPI\n");
    for (k, n) in sweep_settings(s) {
        let b = ev.summary(Method::Mppi, k, n).rate;
        for m in ev
            .methods_in(k, n)
            .into_iter()
            .filter(|&m| m != Method::Mppi)
        {
            let a = ev.summary(m, k, n).rate;
            let success = match a.successes.cmp(&b.successes) {
                std::cmp::Ordering::Greater => "more successes",
                std::cmp::Ordering::Less => "fewer successes",
                std::cmp::Ordering::Equal => "as many successes",
            };
            let _ = writeln!(
                r,
                "- K = {k}, {n} moving, {}: {success} ({}/{} vs {}/{}); cost {}; steps {}.",
                m.name(),
                a.successes,
                a.n,
                b.successes,
                b.n,
                ev.paired(m, Method::Mppi, k, n, |x| x.cost).verdict(),
                ev.paired(m, Method::Mppi, k, n, |x| x.steps as f64)
                    .verdict()
            );
        }
    }
    let _ = writeln!(
        r,
        "\n(\"Lower\"/\"higher\" need the paired 95% interval to exclude zero; with few pairs most differences are not significant.)\n"
    );
    report_wall_clock(r, ev);
    if small == large {
        return;
    }
    let _ = writeln!(
        r,
        "## MPPI's own gap between K = {small} and K = {large}\n\nOver the maps where the method at K = {small} and MPPI at both K succeed: the share of MPPI's cost gap (K = {small} − K = {large}) that the method closes (100%: as good as MPPI at K = {large}).\n\n| method | maps | MPPI K = {small} | MPPI K = {large} | method K = {small} | gap closed |\n|---|---|---|---|---|---|"
    );
    for m in ev.methods_in(small, 0) {
        if let Some(g) = ev.gap_closed(m, small, large) {
            let _ = writeln!(
                r,
                "| {} | {} | {:.1} | {:.1} | {:.1} | {:.0}% |",
                m.name(),
                g.maps,
                g.mppi_small,
                g.mppi_large,
                g.method,
                100.0 * g.share
            );
        }
    }
    let _ = writeln!(r);
}

/// The equal-wall-clock comparison: the compute-matched baselines, the best learned
/// variant against the better of them, and the best method within each time budget.
fn report_wall_clock(r: &mut String, ev: &Evaluation) {
    let small = ev.settings.smallest_samples();
    let c = &ev.compute_match;
    let fit = |name: &str, m: &tmppi_learn::eval::MatchedK| {
        if m.fits {
            format!("{name} fits K = {} ({:.4} ms)", m.samples, m.ms)
        } else {
            format!(
                "**no K of {name} fits**: even K = {} takes {:.4} ms, so it runs there, slower \
                 than the learned step",
                m.samples, m.ms
            )
        }
    };
    let _ = writeln!(
        r,
        "## At equal wall-clock

{} takes {:.4} ms per step at K = {small} (the whole decision: features, proposal, planning; one thread, undisturbed; the median of its timings of up to {} steps on the first map, in {} or more rounds interleaved with the others', which ranged {:.4}–{:.4} ms). In that time {} and {}, each the median of {} rounds timed in turn with the learned method's; each runs on the same maps as `{}` and `{}`.\n",
        c.method.name(),
        c.method_ms,
        tmppi_learn::eval::TIMING_STEPS,
        tmppi_learn::eval::TIMING_ROUNDS,
        c.method_spread_ms[0],
        c.method_spread_ms[1],
        fit("MPPI", &c.mppi),
        fit("MPPI+shift", &c.shift),
        tmppi_learn::eval::TIMING_ROUNDS,
        Method::MppiMatched.name(),
        Method::MppiShiftMatched.name(),
    );
    if let Some(v) = ev.verdict() {
        let _ = writeln!(
            r,
            "**Verdict:** against the better baseline, `{}`: {} at K = {small} has {}/{} successes against {}/{}, paired cost {} ({} pairs): {}.\n",
            v.baseline.name(),
            v.method.name(),
            v.learned.successes,
            v.learned.n,
            v.baseline_rate.successes,
            v.baseline_rate.n,
            fmt_paired(&v.cost, 1),
            v.cost.difference.n,
            if v.pays_for_itself {
                "**it pays for itself: better at the same time per step**"
            } else {
                "**it does not beat sampling more in the same time**"
            }
        );
    }
    let front = ev.front();
    let mut budgets: Vec<f64> = front
        .iter()
        .filter(|p| !p.method.is_matched())
        .map(|p| p.ms)
        .collect();
    budgets.sort_by(f64::total_cmp);
    budgets.dedup();
    let _ = writeln!(
        r,
        "The best within each time budget (every method at every K it ran without moving obstacles: the most successes, then the lowest mean cost; `front.csv` has every point):\n\n| budget ms/step | best | K | its ms | success | mean cost |\n|---|---|---|---|---|---|"
    );
    let mut last = None;
    for budget in budgets {
        let Some(p) = ev.best_within(budget) else {
            continue;
        };
        if last == Some((p.method, p.samples)) {
            continue;
        }
        last = Some((p.method, p.samples));
        let _ = writeln!(
            r,
            "| ≤ {budget:.4} | {} | {} | {:.4} | {}/{} | {:.1} |",
            p.method.name(),
            p.samples,
            p.ms,
            p.summary.rate.successes,
            p.summary.rate.n,
            p.summary.cost.mean
        );
    }
    let _ = writeln!(r);
}

/// The report's figures, with their captions, as drawn.
fn report_figures(r: &mut String, figures: &[Figure]) {
    let _ = writeln!(r, "## Figures\n");
    for f in figures {
        let _ = writeln!(r, "### {}\n\n![{}]({})\n", f.caption, f.caption, f.file);
    }
}

/// A line on a model for the report.
fn describe_model(what: &str, model: &TrainedModel) -> String {
    let c = &model.card;
    let m = &c.model;
    let network = match m.architecture {
        tmppi_learn::model::Architecture::Transformer => format!(
            "a transformer: {} encoder + {} decoder layers, d = {}",
            m.encoder_layers, m.decoder_layers, m.d_model
        ),
        tmppi_learn::model::Architecture::Mlp => format!(
            "a one-pass MLP: {} hidden layers of {}",
            m.encoder_layers, m.d_model
        ),
    };
    let (trained, run_time) = match m.architecture {
        tmppi_learn::model::Architecture::Transformer => (
            " teacher-forced",
            c.autoregressive_validation_loss.map_or(String::new(), |l| {
                format!(", {l:.5} decoding autoregressively")
            }),
        ),
        tmppi_learn::model::Architecture::Mlp => ("", String::new()),
    };
    format!(
        "{what}: `{}` ({network}, {:?} features, loss δ = {}, trained {} epochs; best validation loss {:.5}{trained}{run_time}, against {:.5} for predicting the mean).",
        model.dir.display(),
        c.features,
        c.training.huber_delta,
        c.epochs_run,
        c.best_validation_loss,
        c.mean_baseline_loss,
    )
}

/// report.md: the verdicts, the tables, the figures and the files.
fn write_report(
    task: &str,
    models: &Models<'_>,
    ev: &Evaluation,
    figures: &[Figure],
    out: &Path,
    seconds: f64,
) -> Result<()> {
    let s = &ev.settings;
    let smallest = s.smallest_samples();
    let t = task;
    let mut r = String::new();
    let _ = writeln!(r, "# TransformerMPPI, its learned variants and MPPI: {t}\n");
    report_rejections(&mut r, ev);
    let _ = writeln!(r, "- {}", describe_model("The study's model", models.study));
    if let Some(teacher) = models.teacher {
        let _ = writeln!(r, "- {}", describe_model("The teacher's model", teacher));
    }
    let _ = writeln!(
        r,
        "\n{} held-out maps (seeds {}…{}), the same maps and noise seeds for every method; {} episodes in all, {:.0} s on this machine with the episodes run in parallel \
         (so the per-step times include contention between them).\n",
        s.episodes,
        s.first_seed,
        s.first_seed + s.episodes as u64 - 1,
        ev.episodes.len(),
        seconds
    );
    let _ = writeln!(
        r,
        "Costs and steps are averaged over successful episodes (the study's convention) with 95% Student-t intervals; success rates carry Wilson 95% intervals; the paired columns compare method − MPPI over the episodes where both succeeded (negative: the method is lower).\n\n\
         Methods: `MPPI` is the study's baseline; `TransformerMPPI` the study's (its model's plan replaces MPPI's mean); `+candidate` makes the learned plan a candidate beside MPPI's previous plan and that plan shifted (the cheapest without noise is sampled around, all three are samples); `MPPI+shift` is the candidate mechanism without a model; `Teacher-TMPPI` uses the model trained on the strong teacher's plans; `{}` is MPPI given the best learned variant's time per step.\n",
        Method::MppiMatched.name()
    );
    report_verdicts(&mut r, ev);
    let sweep: Vec<(usize, usize)> = sweep_samples(s).iter().map(|&k| (k, 0)).collect();
    let moving: Vec<(usize, usize)> = s.moving_obstacles.iter().map(|&n| (smallest, n)).collect();
    report_table(
        &mut r,
        ev,
        "Against the number of samples (no moving obstacles)",
        &sweep,
    );
    report_table(
        &mut r,
        ev,
        &format!("Against the number of moving obstacles (K = {smallest})"),
        &moving,
    );
    report_figures(&mut r, figures);
    let _ = writeln!(
        r,
        "## Files\n\n`episodes.csv` (every episode), `by_samples.csv`, `by_moving.csv`, `paired.csv`, `per_episode.csv`, `predicted_vs_mppi.csv` (with its input window, `predicted_input.csv`), `trajectories.csv`, `settings.json`."
    );
    write_atomic(&out.join("report.md"), r.as_bytes())?;
    Ok(())
}
