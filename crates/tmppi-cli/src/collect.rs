//! `tmppi collect` and `tmppi dataset info`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use tmppi::Real;
use tmppi_envs::episode::Env;
use tmppi_envs::task::TaskVisitor;
use tmppi_learn::collect::{CollectProgress, CollectRequest, Driver, collect};
use tmppi_learn::dataset::Dataset;
use tmppi_learn::profile::Profile;
use tmppi_learn::train::TrainedModel;

use crate::{Task, check_counts};

/// Prints to stdout; a closed pipe (`| head`) ends quietly.
pub fn print_stdout(text: &str) -> Result<()> {
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

/// `tmppi collect` as a job: a dataset of a task's MPPI (or teacher) plans on seeded
/// training maps. Plain data: clap fills it from the command line, a library caller
/// from [`Default`]; [`CollectJob::run`] resolves the profile and runs it on the
/// registered task, [`CollectJob::run_task`] on a task of the caller's own.
#[derive(clap::Args, Debug, Clone)]
pub struct CollectJob {
    /// The task.
    #[arg(long, value_parser = crate::parse_task)]
    pub task: Task,
    /// `quick`, `paper`, or a profile TOML file.
    #[arg(long, default_value = "quick")]
    pub profile: String,
    /// Number of training maps (default: the profile's).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub maps: Option<usize>,
    /// K, MPPI samples per step (default: the profile's).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub samples: Option<usize>,
    /// Output folder (default: runs/data-TASK-PROFILE). An existing one is resumed.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Racing: collect on this track CSV, on a map fitted to it, instead of the built-in
    /// track; repeat it for a set of circuits (map i on track i mod n).
    #[arg(long)]
    pub track: Vec<PathBuf>,
    /// Racing: scale a single track file by this factor (default: the smallest scale at
    /// which its tightest corner fits the lane, printed).
    #[arg(long, requires = "track")]
    pub track_scale: Option<f32>,
    /// Collect the teacher's dataset (the profile's `[TASK.teacher]` settings): a strong
    /// offline MPPI labels the states the collecting MPPI visits.
    #[arg(long)]
    pub teacher: bool,
    /// A DAgger round: this model (from `tmppi train` on a teacher's dataset), its plan
    /// a candidate beside MPPI's, drives the episodes at the profile's
    /// `[TASK.teacher.dagger]` K, and the teacher labels the states it visits. Needs
    /// `--teacher` and `--round`.
    #[arg(long, requires_all = ["teacher", "round"])]
    pub driver: Option<PathBuf>,
    /// The DAgger round (1, 2, …): it drives on maps `maps × round` on, which no earlier
    /// round used.
    #[arg(long, requires = "driver", value_parser = crate::parse_positive)]
    pub round: Option<usize>,
    /// Stop after this many new shards (for testing resumption).
    #[arg(long, hide = true)]
    pub stop_after_shards: Option<usize>,
}

impl Default for CollectJob {
    fn default() -> Self {
        Self {
            task: Task::Nav2d,
            profile: "quick".into(),
            maps: None,
            samples: None,
            out: None,
            track: Vec::new(),
            track_scale: None,
            teacher: false,
            driver: None,
            round: None,
            stop_after_shards: None,
        }
    }
}

fn progress_bar(maps: usize, what: &str) -> ProgressBar {
    ProgressBar::new(maps as u64).with_style(
        ProgressStyle::with_template(&format!(
            "{what} [{{bar:30}}] {{pos}}/{{len}} maps, {{msg}} examples, {{elapsed}} elapsed, ETA {{eta}}"
        ))
        .expect("valid template"),
    )
}

impl CollectJob {
    /// Collects on the registered task `self.task` with the profile `self.profile`
    /// names; returns the dataset folder.
    pub fn run(&self) -> Result<PathBuf> {
        let profile = Profile::resolve(&self.profile)?;
        let options = tmppi_envs::task::given(crate::track_options(&self.track, self.track_scale));
        self.task.visit(
            &options,
            CollectVisitor {
                job: self,
                profile: &profile,
            },
        )?
    }

    /// Collects on `task`, any [`tmppi_envs::task::Task`] (`self.task` is not read),
    /// with its settings from `profile` (its section named [`Task::NAME`]); no moving
    /// obstacles, the task's own MPPI settings with the profile's K. Returns the
    /// dataset folder.
    ///
    /// [`Task::NAME`]: tmppi_envs::task::Task::NAME
    pub fn run_task<T: tmppi_envs::task::Task>(
        &self,
        task: T,
        profile: &Profile,
    ) -> Result<PathBuf> {
        check_counts(&[
            ("maps", self.maps),
            ("samples", self.samples),
            ("round", self.round),
        ])?;
        let task_name = task.name();
        crate::note_tracks(&task.describe());
        let mut settings = profile
            .task(task_name)?
            .collect_settings(self.teacher)?
            .clone();
        settings.maps = self.maps.unwrap_or(settings.maps);
        settings.samples = self.samples.unwrap_or(settings.samples);
        let driver = match (&self.driver, self.round) {
            (Some(dir), Some(round)) => {
                let dagger = profile.task(task_name)?.dagger_settings()?;
                let model = TrainedModel::load(dir)
                    .with_context(|| format!("cannot load the driver {}", dir.display()))?;
                Some((
                    Driver {
                        model,
                        samples: dagger.samples,
                    },
                    round,
                ))
            }
            (Some(_), None) => anyhow::bail!("driver: a DAgger driver needs its round"),
            _ => None,
        };
        let out = self.out.clone().unwrap_or_else(|| {
            let suffix = match (&driver, self.teacher) {
                (Some((_, round)), _) => format!("-dagger-{round}"),
                (None, true) => "-teacher".into(),
                (None, false) => String::new(),
            };
            PathBuf::from(format!("runs/data-{task_name}-{}{suffix}", profile.name))
        });
        let bar = progress_bar(settings.maps, &format!("collect {task_name}"));
        let show = |p: CollectProgress| {
            if let Some(notice) = &p.notice {
                // On stderr whether or not it is a terminal (a hidden bar prints nothing).
                bar.suspend(|| eprintln!("{notice}"));
                return;
            }
            bar.set_position(p.maps_done as u64);
            bar.set_message(p.examples.to_string());
        };
        let probe = task.episode(0, 0)?;
        let request = CollectRequest {
            task: task_name.into(),
            profile: profile.name.clone(),
            settings: settings.clone(),
            mppi: probe.default_mppi(),
            task_config: task.describe(),
            stop_after_shards: self.stop_after_shards,
            first_map: driver
                .as_ref()
                .map_or(0, |(_, round)| round * settings.maps),
            driver: driver.as_ref().map(|(d, _)| d.clone()),
        };
        let started = std::time::Instant::now();
        let manifest = collect(&request, &out, |seed| task.episode(seed, 0), &show)?;
        bar.finish();
        let successes: usize = manifest.shards.iter().map(|s| s.successes).sum();
        let maps: usize = manifest.shards.iter().map(|s| s.map_seeds.len()).sum();
        eprintln!(
            "{}: {} of {} shards, {maps} maps ({successes} successful episodes), {} examples in {:.1} s; {}",
            out.display(),
            manifest.shards.len(),
            manifest.shard_count(),
            manifest.examples(),
            started.elapsed().as_secs_f64(),
            if manifest.complete {
                "complete"
            } else {
                "stopped early: run again to resume"
            }
        );
        Ok(out)
    }
}

/// [`CollectJob::run_task`] for a registered task.
struct CollectVisitor<'a> {
    job: &'a CollectJob,
    profile: &'a Profile,
}

impl TaskVisitor for CollectVisitor<'_> {
    type Output = Result<PathBuf>;

    fn visit<T: tmppi_envs::task::Task>(self, task: T) -> Result<PathBuf> {
        self.job.run_task(task, self.profile)
    }
}

/// Min, max and mean of each column of a row-major table.
fn column_stats(data: &[Real], columns: usize) -> Vec<(Real, Real, f64)> {
    let mut stats = vec![(Real::INFINITY, Real::NEG_INFINITY, 0.0f64); columns];
    let rows = data.len() / columns.max(1);
    for row in data.chunks_exact(columns) {
        for (s, &v) in stats.iter_mut().zip(row) {
            s.0 = s.0.min(v);
            s.1 = s.1.max(v);
            s.2 += v as f64;
        }
    }
    for s in &mut stats {
        s.2 /= rows.max(1) as f64;
    }
    stats
}

/// `tmppi dataset info DIR`.
pub fn info(dir: &Path) -> Result<()> {
    let data =
        Dataset::open(dir).with_context(|| format!("cannot open the dataset {}", dir.display()))?;
    let m = &data.manifest;
    let n = data.examples.len();
    let (train, val) = data.split(tmppi_learn::dataset::VALIDATION_SHARE);
    let successes: usize = m.shards.iter().map(|s| s.successes).sum();
    let bytes: u64 = m
        .shards
        .iter()
        .filter_map(|s| std::fs::metadata(dir.join(&s.file)).ok())
        .map(|md| md.len())
        .sum();
    let mut text = String::new();
    macro_rules! line {
        ($($arg:tt)*) => {{
            let _ = writeln!(text, $($arg)*);
        }};
    }
    line!("dataset   {}", dir.display());
    line!(
        "task      {} (profile {}), MPPI K = {}, H = {}",
        m.task,
        m.profile,
        m.mppi.samples,
        m.horizon
    );
    line!(
        "maps      {} ({} successful episodes), seeds {}..={}",
        m.map_seeds.len(),
        successes,
        m.map_seeds.first().copied().unwrap_or(0),
        m.map_seeds.last().copied().unwrap_or(0)
    );
    line!(
        "shards    {} ({:.1} MiB)",
        m.shards.len(),
        bytes as f64 / (1 << 20) as f64
    );
    line!(
        "examples  {n} (training {}, validation {} by map)",
        train.len(),
        val.len()
    );
    line!("features  {n} × {} × {} (k × F)", m.history, m.feature_dim);
    line!("plans     {n} × {} × {} (H × m)", m.horizon, m.control_dim);
    // Ranges of the newest feature vector of each example, and of every planned control.
    let newest: Vec<Real> = data
        .examples
        .features
        .chunks_exact(m.history * m.feature_dim)
        .flat_map(|e| e[(m.history - 1) * m.feature_dim..].to_vec())
        .collect();
    line!("\nfeature      min        max        mean");
    for (j, (lo, hi, mean)) in column_stats(&newest, m.feature_dim).into_iter().enumerate() {
        line!("{j:7} {lo:10.4} {hi:10.4} {mean:10.4}");
    }
    line!("\ncontrol      min        max        mean");
    for (j, (lo, hi, mean)) in column_stats(&data.examples.plans, m.control_dim)
        .into_iter()
        .enumerate()
    {
        line!("{j:7} {lo:10.4} {hi:10.4} {mean:10.4}");
    }
    print_stdout(&text)
}
