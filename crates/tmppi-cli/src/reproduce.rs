//! `tmppi reproduce`: collect → train → eval → report, resuming finished stages.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;

use crate::Task;
use crate::collect::CollectJob;
use crate::eval::EvalJob;
use crate::files::{write_atomic, write_json};
use crate::train::TrainJob;
use tmppi_learn::files::{FolderKind, claim_folder, sha256_hex, sha256_of_file};
use tmppi_learn::profile::Profile;

/// Which tasks to reproduce: one task's name, or `all` (also `both`) for every
/// registered task the profile defines, in registry order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskSet {
    /// One task.
    One(Task),
    /// Every task the profile defines.
    All,
}

/// Parses a [`TaskSet`].
pub fn parse_task_set(text: &str) -> Result<TaskSet, String> {
    match text {
        "all" | "both" => Ok(TaskSet::All),
        name => crate::parse_task(name).map(TaskSet::One),
    }
}

/// `tmppi reproduce` as a job: the whole study for a task, composed of the other jobs
/// (collect, train, eval), resuming finished stages.
#[derive(clap::Args, Debug, Clone)]
pub struct ReproduceJob {
    /// The task, or `all` (also `both`).
    #[arg(long, default_value = "nav2d", value_parser = parse_task_set)]
    pub task: TaskSet,
    /// `quick`, `paper`, or a profile TOML file.
    #[arg(long, default_value = "quick")]
    pub profile: String,
    /// Output folder (default: runs/reproduce-PROFILE); finished stages in it are kept.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(serde::Serialize)]
struct StageTime {
    task: &'static str,
    stage: String,
    seconds: f64,
    skipped: bool,
}

impl Default for ReproduceJob {
    fn default() -> Self {
        Self {
            task: TaskSet::One(Task::Nav2d),
            profile: "quick".into(),
            out: None,
        }
    }
}

impl ReproduceJob {
    /// Runs every stage not yet finished; returns the reproduction folder.
    pub fn run(&self) -> Result<PathBuf> {
        reproduce(self)
    }
}

fn reproduce(args: &ReproduceJob) -> Result<PathBuf> {
    let profile = Profile::resolve(&args.profile)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/reproduce-{}", profile.name)));
    // Every task's settings are checked before any stage runs: a task the profile
    // leaves out is an error now, not after the tasks before it.
    let tasks: Vec<Task> = match args.task {
        TaskSet::One(task) => vec![task],
        TaskSet::All => Task::ALL
            .iter()
            .copied()
            .filter(|t| profile.tasks.contains_key(t.name()))
            .collect(),
    };
    for task in &tasks {
        profile.task(task.name())?;
    }
    // Held to the end: one reproduction at a time writes this folder.
    let _claim = claim_folder(&out, FolderKind::Reproduction)?;
    let started = Instant::now();
    let mut times = Vec::new();
    for &task in &tasks {
        reproduce_task(
            task,
            &args.profile,
            &profile,
            &out.join(task.name()),
            &mut times,
        )?;
    }
    let total = started.elapsed().as_secs_f64();
    write_json(&out.join("stage_times.json"), &times)?;
    let mut report = format!(
        "# TransformerMPPI reproduction, profile `{}`\n\n",
        profile.name
    );
    let _ = writeln!(report, "| task | stage | seconds | |\n|---|---|---|---|");
    for t in &times {
        let _ = writeln!(
            report,
            "| {} | {} | {:.0} | {} |",
            t.task,
            t.stage,
            t.seconds,
            if t.skipped { "already done" } else { "" }
        );
    }
    let _ = writeln!(report, "\nWall-clock of this run: {total:.0} s.\n");
    for &task in &tasks {
        let _ = writeln!(
            report,
            "- [{}]({}/eval/report.md)",
            task.name(),
            task.name()
        );
    }
    write_atomic(&out.join("report.md"), report.as_bytes())?;
    eprintln!(
        "reproduction finished in {total:.0} s; see {}",
        out.join("report.md").display()
    );
    Ok(out)
}

/// Each stage folder's `fingerprint.json`: the hash of what the stage was run from (its
/// resolved settings and its inputs' checksums) and whether it finished.
const FINGERPRINT: &str = "fingerprint.json";

#[derive(serde::Serialize, serde::Deserialize, PartialEq)]
struct Fingerprint {
    sha256: String,
    finished: bool,
}

/// A name beside `folder` that nothing has: `NAME.old`, else `NAME.old-2`, `-3`, …, so
/// a stale stage is moved aside without replacing an older one.
fn aside_name(folder: &Path) -> PathBuf {
    let first = folder.with_extension("old");
    if !first.exists() {
        return first;
    }
    (2..)
        .map(|n| folder.with_extension(format!("old-{n}")))
        .find(|p| !p.exists())
        .expect("some name is free")
}

/// The SHA-256 of the JSON of `parts`: the fingerprint of a stage made from them.
fn fingerprint(parts: &impl serde::Serialize) -> Result<String> {
    Ok(sha256_hex(&serde_json::to_vec(parts)?))
}

/// Where a stage folder stands against the fingerprint it should have.
enum StageState {
    /// Finished with these settings and inputs.
    Done,
    /// Started with them (a killed run): the stage resumes.
    Started,
    /// Absent, or made from something else.
    Stale(String),
}

fn stage_state(folder: &Path, sha256: &str) -> StageState {
    let path = folder.join(FINGERPRINT);
    let recorded = tmppi_learn::files::read_text_capped(&path, tmppi_learn::files::cap::RECORD)
        .ok()
        .and_then(|t| serde_json::from_str::<Fingerprint>(&t).ok());
    match recorded {
        Some(f) if f.sha256 == sha256 && f.finished => StageState::Done,
        Some(f) if f.sha256 == sha256 => StageState::Started,
        Some(_) => StageState::Stale("was made from other settings or inputs".into()),
        None if folder.exists() => StageState::Stale(format!("has no {FINGERPRINT}")),
        None => StageState::Stale(String::new()),
    }
}

/// Checks every file of a finished stage's folder against its checksum.
fn verify_stage(kind: FolderKind, folder: &Path) -> Result<()> {
    match kind {
        FolderKind::Dataset => drop(tmppi_learn::dataset::Dataset::open(folder)?),
        FolderKind::Model => drop(tmppi_learn::train::TrainedModel::load(folder)?),
        FolderKind::Evaluation => {
            if !folder.join(tmppi_learn::files::FINISHED).exists() {
                anyhow::bail!("{} has no finished record", folder.display());
            }
            // Any request: only the files are checked here (the fingerprint matched).
            tmppi_learn::files::verify_finished_files(folder)?;
        }
        other => anyhow::bail!("{} is not a stage", other.describe()),
    }
    Ok(())
}

/// The stages of one task's reproduction, and the time each took.
struct Stages<'a> {
    task: Task,
    times: &'a mut Vec<StageTime>,
}

impl Stages<'_> {
    /// Runs a stage unless its folder holds its fingerprint, finished. A folder made from
    /// other settings or inputs is moved aside to `NAME.old` (never deleted), with a
    /// word on why, and the stage runs again; the fingerprints chain, so every later
    /// stage follows.
    fn run(
        &mut self,
        name: &str,
        kind: FolderKind,
        folder: &Path,
        sha256: &str,
        work: &mut dyn FnMut() -> Result<()>,
    ) -> Result<()> {
        let task = self.task.name();
        let started = Instant::now();
        let state = stage_state(folder, sha256);
        let done = matches!(state, StageState::Done);
        if done {
            // A finished stage is kept only if every file of it is intact.
            verify_stage(kind, folder).map_err(|e| {
                anyhow::anyhow!(
                    "{task} {name}: {e:#}; the stage is finished and is never rewritten: move                      {} aside (or remove it) to run it again",
                    folder.display()
                )
            })?;
        }
        if let StageState::Stale(why) = &state
            && folder.exists()
        {
            let aside = aside_name(folder);
            std::fs::rename(folder, &aside)?;
            eprintln!(
                "== {task} {name}: {} {why}; moved to {} and run again",
                folder.display(),
                aside.display()
            );
        }
        if !done {
            eprintln!("== {task} {name}");
            let mut record = Fingerprint {
                sha256: sha256.to_string(),
                finished: false,
            };
            // The folder is the stage command's, marked as such before the fingerprint
            // goes in; the command then takes its lock itself (the reproduction's own
            // lock keeps others out meanwhile).
            let claim = claim_folder(folder, kind)?;
            write_json(&folder.join(FINGERPRINT), &record)?;
            drop(claim);
            work()?;
            record.finished = true;
            write_json(&folder.join(FINGERPRINT), &record)?;
        }
        self.times.push(StageTime {
            task,
            stage: name.to_string(),
            seconds: started.elapsed().as_secs_f64(),
            skipped: done,
        });
        Ok(())
    }

    /// A collect stage into `args.out` (its fingerprint `collect_sha`), then a train
    /// stage on it and the `earlier` datasets into `model`; returns the train stage's
    /// fingerprint.
    fn collect_and_train(
        &mut self,
        names: [&str; 2],
        args: CollectJob,
        collect_sha: &str,
        earlier: &[PathBuf],
        train_settings: &tmppi_learn::train::TrainSettings,
        model: &Path,
    ) -> Result<String> {
        let data = args
            .out
            .clone()
            .expect("a reproduce stage names its folder");
        let task = self.task.name();
        self.run(
            names[0],
            FolderKind::Dataset,
            &data,
            collect_sha,
            &mut || args.run().map(drop),
        )?;
        // The next stage reads the dataset: its task first, then its checksums.
        let manifest = tmppi_learn::dataset::Manifest::load(&data)?;
        if manifest.task != task || manifest.teacher.is_some() != args.teacher {
            anyhow::bail!(
                "{} holds a `{}` dataset{}, not the `{task}` one this stage made",
                data.display(),
                manifest.task,
                if manifest.teacher.is_some() {
                    " with a teacher"
                } else {
                    ""
                },
            );
        }
        let mut datasets = earlier.to_vec();
        datasets.push(data);
        let checksums = datasets
            .iter()
            .map(|d| {
                Ok([
                    sha256_of_file(&d.join(tmppi_learn::dataset::MANIFEST))?,
                    sha256_of_file(&d.join(tmppi_learn::dataset::NORMALISERS))?,
                ])
            })
            .collect::<Result<Vec<_>>>()?;
        // One dataset: the fingerprint it had before DAgger rounds existed.
        let train_sha = match checksums.as_slice() {
            [[manifest, normalisers]] => {
                fingerprint(&("train", collect_sha, train_settings, manifest, normalisers))?
            }
            all => fingerprint(&("train", collect_sha, train_settings, all))?,
        };
        self.run(names[1], FolderKind::Model, model, &train_sha, &mut || {
            TrainJob {
                data: datasets.clone(),
                profile: args.profile.clone(),
                epochs: None,
                out: Some(model.to_path_buf()),
            }
            .run()
            .map(drop)
        })?;
        Ok(train_sha)
    }
}

fn reproduce_task(
    task: Task,
    profile_arg: &str,
    profile: &Profile,
    dir: &Path,
    times: &mut Vec<StageTime>,
) -> Result<()> {
    let settings_of = profile.task(task.name())?;
    let mut stages = Stages { task, times };
    let collect_args = |out: PathBuf, teacher: bool, driver: Option<(PathBuf, usize)>| CollectJob {
        task,
        profile: profile_arg.into(),
        out: Some(out),
        teacher,
        round: driver.as_ref().map(|d| d.1),
        driver: driver.map(|d| d.0),
        ..CollectJob::default()
    };
    // The study's dataset and model.
    let (data, model) = (dir.join("data"), dir.join("model"));
    let collect_sha = fingerprint(&("collect", task.name(), &settings_of.collect))?;
    let train_sha = stages.collect_and_train(
        ["collect", "train"],
        collect_args(data, false, None),
        &collect_sha,
        &[],
        &settings_of.train,
        &model,
    )?;
    let mut eval_inputs = vec![
        train_sha,
        sha256_of_file(&model.join(tmppi_learn::train::CONFIG))?,
    ];
    // The teacher's, then each DAgger round's: the last model is the one evaluated.
    let mut teacher_model = None;
    if let Some(t) = &settings_of.teacher {
        let (data, mut last) = (dir.join("data-teacher"), dir.join("model-teacher"));
        let collect_sha = fingerprint(&("collect-teacher", task.name(), &t.collect))?;
        let mut train_sha = stages.collect_and_train(
            ["collect-teacher", "train-teacher"],
            collect_args(data.clone(), true, None),
            &collect_sha,
            &[],
            &t.train,
            &last,
        )?;
        let mut datasets = vec![data];
        for round in 1..=t.dagger.as_ref().map_or(0, |d| d.rounds) {
            let data = dir.join(format!("data-dagger-{round}"));
            let model = dir.join(format!("model-dagger-{round}"));
            let collect_sha = fingerprint(&(
                "collect-dagger",
                round,
                task.name(),
                &t.collect,
                &t.dagger,
                &train_sha,
            ))?;
            train_sha = stages.collect_and_train(
                [
                    &format!("collect-dagger-{round}"),
                    &format!("train-dagger-{round}"),
                ],
                collect_args(data.clone(), true, Some((last.clone(), round))),
                &collect_sha,
                &datasets,
                &t.train,
                &model,
            )?;
            datasets.push(data);
            last = model;
        }
        eval_inputs.push(train_sha);
        eval_inputs.push(sha256_of_file(&last.join(tmppi_learn::train::CONFIG))?);
        teacher_model = Some(last);
    }
    let eval = dir.join("eval");
    let eval_job = EvalJob {
        task,
        model: model.clone(),
        teacher_model: teacher_model.clone(),
        profile: profile_arg.into(),
        out: Some(eval.clone()),
        ..EvalJob::default()
    };
    let eval_settings = eval_job.settings(profile, task.name())?;
    let eval_sha = fingerprint(&("eval", &eval_settings, &eval_inputs))?;
    stages.run(
        "eval",
        FolderKind::Evaluation,
        &eval,
        &eval_sha,
        &mut || eval_job.run_with(profile).map(drop),
    )?;
    Ok(())
}
