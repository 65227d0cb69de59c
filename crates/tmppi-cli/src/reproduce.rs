//! `tmppi reproduce`: collect → train → eval → report, resuming finished stages.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use clap::ValueEnum;

use crate::Task;
use crate::collect::CollectArgs;
use crate::eval::{EvalArgs, evaluate_task, settings};
use crate::files::{write_atomic, write_json};
use crate::train::TrainArgs;
use tmppi_learn::profile::Profile;

/// Which tasks to reproduce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Which {
    /// Navigation only.
    Nav2d,
    /// Racing only.
    Racing,
    /// Both, navigation first.
    Both,
}

/// Options of `tmppi reproduce`.
#[derive(clap::Args, Debug, Clone)]
pub struct ReproduceArgs {
    /// The task(s).
    #[arg(long, value_enum, default_value = "nav2d")]
    pub task: Which,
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
    stage: &'static str,
    seconds: f64,
    skipped: bool,
}

/// `tmppi reproduce`.
pub fn run(args: &ReproduceArgs) -> Result<()> {
    let profile = Profile::resolve(&args.profile)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/reproduce-{}", profile.name)));
    std::fs::create_dir_all(&out)?;
    let tasks: &[Task] = match args.task {
        Which::Nav2d => &[Task::Nav2d],
        Which::Racing => &[Task::Racing],
        Which::Both => &[Task::Nav2d, Task::Racing],
    };
    let started = Instant::now();
    let mut times = Vec::new();
    for &task in tasks {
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
    for &task in tasks {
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
    Ok(())
}

fn reproduce_task(
    task: Task,
    profile_arg: &str,
    profile: &Profile,
    dir: &Path,
    times: &mut Vec<StageTime>,
) -> Result<()> {
    let data = dir.join("data");
    let model = dir.join("model");
    let eval = dir.join("eval");
    let mut stage =
        |name: &'static str, done: bool, work: &mut dyn FnMut() -> Result<()>| -> Result<()> {
            let started = Instant::now();
            if !done {
                eprintln!("== {} {name}", task.name());
                work()?;
            }
            times.push(StageTime {
                task: task.name(),
                stage: name,
                seconds: started.elapsed().as_secs_f64(),
                skipped: done,
            });
            Ok(())
        };
    let collected = tmppi_learn::dataset::Manifest::load(&data).is_ok_and(|m| m.complete)
        && data.join(tmppi_learn::dataset::NORMALISERS).exists();
    stage("collect", collected, &mut || {
        crate::collect::run(&CollectArgs {
            task,
            profile: profile_arg.into(),
            maps: None,
            samples: None,
            out: Some(data.clone()),
            stop_after_shards: None,
        })
    })?;
    let trained = model.join(tmppi_learn::train::CONFIG).exists();
    stage("train", trained, &mut || {
        crate::train::run(&TrainArgs {
            data: data.clone(),
            profile: profile_arg.into(),
            epochs: None,
            out: Some(model.clone()),
        })
    })?;
    let evaluated = eval.join("report.md").exists();
    let eval_args = EvalArgs {
        task,
        model: model.clone(),
        profile: profile_arg.into(),
        episodes: None,
        samples: None,
        moving: None,
        out: Some(eval.clone()),
    };
    let eval_settings = settings(&eval_args, profile);
    stage("eval", evaluated, &mut || {
        evaluate_task(task, &model, &eval_settings, &eval)
    })?;
    Ok(())
}
