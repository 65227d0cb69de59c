//! `tmppi eval`: MPPI against TransformerMPPI on held-out maps, the CSVs, the study's
//! pictures and a report.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use tmppi::Real;
use tmppi_envs::episode::Env;
use tmppi_envs::task::{TaskOptions, TaskVisitor};
use tmppi_learn::dataset::EVALUATION_SEED_BASE;
use tmppi_learn::eval::{
    EpisodeResult, EvalSettings, Evaluation, Method, SettingSummary, evaluate,
};
use tmppi_learn::profile::Profile;
use tmppi_learn::stats::{MeanCi, Paired, Rate};
use tmppi_learn::train::TrainedModel;

use crate::Task;
use crate::charts::{BarSeries, BoxSeries, Labels, LineSeriesData, bars, boxes, lines};
use crate::files::{write_atomic, write_json};
use crate::plot::{Scene, draw_scene};
use tmppi_learn::files::{FolderKind, FolderLock, claim_folder};

/// Options of `tmppi eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// The task.
    #[arg(long, value_parser = crate::parse_task)]
    pub task: Task,
    /// The model folder (from `tmppi train`).
    #[arg(long)]
    pub model: PathBuf,
    /// `quick`, `paper`, or a profile TOML file: sample counts, moving obstacles,
    /// episodes.
    #[arg(long, default_value = "quick")]
    pub profile: String,
    /// Episodes (held-out maps) per setting (default: the profile's).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Sample counts to sweep, comma-separated (default: the profile's).
    #[arg(long, value_delimiter = ',')]
    pub samples: Option<Vec<usize>>,
    /// Numbers of moving obstacles to sweep, comma-separated (default: the profile's).
    #[arg(long, value_delimiter = ',')]
    pub moving: Option<Vec<usize>>,
    /// Output folder (default: runs/eval-TASK-PROFILE).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The evaluation settings `args` ask for.
pub fn settings(args: &EvalArgs, profile: &Profile) -> Result<EvalSettings> {
    let mut s = profile.task(args.task.name())?.eval.clone();
    if let Some(e) = args.episodes {
        s.episodes = e;
    }
    if let Some(k) = &args.samples {
        s.samples = k.clone();
    }
    if let Some(m) = &args.moving {
        s.moving_obstacles = m.clone();
    }
    Ok(s)
}

/// `tmppi eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let profile = Profile::resolve(&args.profile)?;
    let settings = settings(args, &profile)?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!("runs/eval-{}-{}", args.task.name(), profile.name))
    });
    evaluate_task(args.task, &args.model, &settings, &out)
}

/// Runs the evaluation of `task` with the model in `model_dir` and writes everything
/// into `out`.
pub fn evaluate_task(
    task: Task,
    model_dir: &Path,
    settings: &EvalSettings,
    out: &Path,
) -> Result<()> {
    let model = TrainedModel::load(model_dir)
        .with_context(|| format!("cannot load the model {}", model_dir.display()))?;
    if model.card.task != task.name() {
        bail!(
            "the model in {} was trained for `{}`, not `{}`",
            model_dir.display(),
            model.card.task,
            task.name()
        );
    }
    // Everything is checked before the folder is touched.
    settings.validate()?;
    claim_folder(out, FolderKind::Evaluation)?;
    let _lock = FolderLock::acquire(out)?;
    write_json(&out.join("settings.json"), settings)?;
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template(&format!(
            "eval {} [{{bar:30}}] {{pos}}/{{len}} episodes ({{elapsed}}, ETA {{eta}})",
            task.name()
        ))
        .expect("valid template"),
    );
    let show = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let started = std::time::Instant::now();
    let (evaluation, scene) = task.visit(
        &TaskOptions::default(),
        EvalVisitor {
            settings,
            model: &model,
            show: &show,
        },
    )??;
    bar.finish();
    let seconds = started.elapsed().as_secs_f64();
    write_outputs(task, &model, &evaluation, scene, out, seconds)?;
    eprintln!(
        "{}: {} episodes in {seconds:.0} s; report in {}",
        task.name(),
        evaluation.episodes.len(),
        out.join("report.md").display()
    );
    Ok(())
}

/// `tmppi eval` for any registered task: both methods on the same held-out maps, and
/// the scene of the first one for the pictures.
struct EvalVisitor<'a> {
    settings: &'a EvalSettings,
    model: &'a TrainedModel,
    show: &'a (dyn Fn(usize, usize) + Sync),
}

impl TaskVisitor for EvalVisitor<'_> {
    type Output = Result<(Evaluation, Scene)>;

    fn visit<T: tmppi_envs::task::Task>(self, task: T) -> Result<(Evaluation, Scene)> {
        let make = |seed, moving| task.episode(seed, moving);
        let env = make(EVALUATION_SEED_BASE, 0)?;
        let evaluation = evaluate(
            self.settings,
            &env.default_mppi(),
            self.model,
            make,
            self.show,
        )?;
        let scene = Scene::of_map(&task.map(), env.obstacles().radius())
            .with_obstacles(env.obstacles().centres().to_vec(), Vec::new());
        Ok((evaluation, scene))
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

/// Writes everything an evaluation produced: the CSVs, the pictures, the report.
fn write_outputs(
    task: Task,
    model: &TrainedModel,
    ev: &Evaluation,
    scene: Scene,
    out: &Path,
    seconds: f64,
) -> Result<()> {
    write_csvs(ev, out)?;
    draw_figures(task, ev, scene, out)?;
    write_report(task, model, ev, out, seconds)
}

/// The sample counts of the sweep, sorted, each once.
fn sweep_samples(s: &EvalSettings) -> Vec<usize> {
    let mut samples = s.samples.clone();
    samples.sort_unstable();
    samples.dedup();
    samples
}

/// episodes.csv, by_samples.csv, by_moving.csv, paired.csv, per_episode.csv,
/// predicted_vs_mppi.csv and trajectories.csv.
fn write_csvs(ev: &Evaluation, out: &Path) -> Result<()> {
    let e = &ev.episodes;
    let s = &ev.settings;
    let smallest = s.smallest_samples();
    let samples = sweep_samples(s);

    // episodes.csv: the raw results.
    let mut csv = String::from(
        "seed,episode,method,samples,moving_obstacles,success,collision,steps,cost,inference_ms,mppi_ms,rejected_proposals\n",
    );
    for r in e {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{:.3},{:.4},{:.4},{}",
            r.seed,
            r.episode,
            r.method.name(),
            r.samples,
            r.moving_obstacles,
            r.success,
            r.collision,
            r.steps,
            r.cost,
            r.inference_ms,
            r.mppi_ms,
            r.rejected_proposals
        );
    }
    write_atomic(&out.join("episodes.csv"), csv.as_bytes())?;

    // by_samples.csv and by_moving.csv: one row per method and setting.
    let header = "method,samples,moving_obstacles,episodes,successes,success_rate,success_ci_low,success_ci_high,collisions,mean_cost,cost_ci_half,cost_n,mean_steps,steps_ci_half,inference_ms,mppi_ms,rejected_proposals\n";
    let row = |csv: &mut String, m: Method, k: usize, moving: usize| {
        let x = ev.summary(m, k, moving);
        let _ = writeln!(
            csv,
            "{},{k},{moving},{},{},{:.4},{:.4},{:.4},{},{:.3},{:.3},{},{:.2},{:.2},{:.4},{:.4},{}",
            m.name(),
            x.rate.n,
            x.rate.successes,
            x.rate.value(),
            x.rate.low,
            x.rate.high,
            x.collisions,
            x.cost.mean,
            x.cost.half_width,
            x.cost.n,
            x.steps.mean,
            x.steps.half_width,
            x.inference_ms,
            x.mppi_ms,
            x.rejected
        );
    };
    let mut by_samples = header.to_string();
    let mut by_moving = header.to_string();
    for m in Method::BOTH {
        for &k in &samples {
            row(&mut by_samples, m, k, 0);
        }
        for &n in &s.moving_obstacles {
            row(&mut by_moving, m, smallest, n);
        }
    }
    write_atomic(&out.join("by_samples.csv"), by_samples.as_bytes())?;
    write_atomic(&out.join("by_moving.csv"), by_moving.as_bytes())?;

    // paired.csv: TransformerMPPI − MPPI over episodes where both succeeded.
    let mut pcsv = String::from(
        "samples,moving_obstacles,quantity,pairs,mean_transformer_mppi,mean_mppi,difference,ci_half,verdict\n",
    );
    let settings_list: Vec<(usize, usize)> = samples
        .iter()
        .map(|&k| (k, 0))
        .chain(
            s.moving_obstacles
                .iter()
                .filter(|&&n| n != 0)
                .map(|&n| (smallest, n)),
        )
        .collect();
    for &(k, n) in &settings_list {
        for (name, f) in [
            (
                "cost",
                (|r: &EpisodeResult| r.cost) as fn(&EpisodeResult) -> f64,
            ),
            ("steps", |r| r.steps as f64),
        ] {
            let p = ev.paired(k, n, f);
            let _ = writeln!(
                pcsv,
                "{k},{n},{name},{},{:.3},{:.3},{:.3},{:.3},{}",
                p.difference.n,
                p.mean_a,
                p.mean_b,
                p.difference.mean,
                p.difference.half_width,
                p.verdict()
            );
        }
    }
    write_atomic(&out.join("paired.csv"), pcsv.as_bytes())?;

    // per_episode.csv at the smallest K.
    let mut per = String::from("episode,method,success,steps,cost\n");
    for m in Method::BOTH {
        for r in ev.select(m, smallest, 0) {
            let _ = writeln!(
                per,
                "{},{},{},{},{:.3}",
                r.episode,
                m.name(),
                r.success,
                r.steps,
                r.cost
            );
        }
    }
    write_atomic(&out.join("per_episode.csv"), per.as_bytes())?;

    // predicted_vs_mppi.csv and trajectories.csv.
    let mut pred = String::from("horizon_step,control,predicted,mppi\n");
    let mdim = ev.control_dim;
    for (i, (p, q)) in ev.predicted.iter().zip(&ev.mppi_plan).enumerate() {
        let _ = writeln!(pred, "{},{},{p},{q}", i / mdim, i % mdim);
    }
    write_atomic(&out.join("predicted_vs_mppi.csv"), pred.as_bytes())?;
    let mut traj = String::from("method,step,x_m,y_m\n");
    for (m, path) in &ev.trajectories {
        for (i, p) in path.iter().enumerate() {
            let _ = writeln!(traj, "{},{i},{},{}", m.name(), p[0], p[1]);
        }
    }
    write_atomic(&out.join("trajectories.csv"), traj.as_bytes())?;
    Ok(())
}

/// The study's pictures, PNG and SVG.
fn draw_figures(task: Task, ev: &Evaluation, scene: Scene, out: &Path) -> Result<()> {
    let s = &ev.settings;
    let smallest = s.smallest_samples();
    let samples = sweep_samples(s);

    // The pictures.
    let cats: Vec<String> = samples.iter().map(|k| k.to_string()).collect();
    let bar_series = |value: fn(&SettingSummary) -> &MeanCi| -> Vec<BarSeries> {
        Method::BOTH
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
    let t = task.name();
    bars(
        &out.join("cost_vs_samples_bars"),
        &Labels {
            title: &format!("{t}: average cost of successful episodes (95% CI)"),
            x: "samples K",
            y: "episode cost",
        },
        &cats,
        &bar_series(|x| &x.cost),
    )?;
    bars(
        &out.join("steps_vs_samples_bars"),
        &Labels {
            title: &format!("{t}: average steps of successful episodes (95% CI)"),
            x: "samples K",
            y: "steps",
        },
        &cats,
        &bar_series(|x| &x.steps),
    )?;
    let box_series: Vec<BoxSeries> = Method::BOTH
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
        &out.join("cost_vs_samples_box"),
        &Labels {
            title: &format!("{t}: cost of successful episodes"),
            x: "samples K",
            y: "episode cost",
        },
        &cats,
        &box_series,
    )?;
    for (stem, what, value) in [
        (
            "cost_per_episode",
            "episode cost",
            (|r: &EpisodeResult| r.cost) as fn(&EpisodeResult) -> f64,
        ),
        ("steps_per_episode", "steps", |r| r.steps as f64),
    ] {
        let series: Vec<LineSeriesData> = Method::BOTH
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
            &out.join(stem),
            &Labels {
                title: &format!("{t}: {what} per episode at K = {smallest} (× = failed)"),
                x: "episode",
                y: what,
            },
            &series,
        )?;
    }
    let moving_series: Vec<LineSeriesData> = Method::BOTH
        .iter()
        .map(|&m| LineSeriesData {
            name: m.name().into(),
            points: s
                .moving_obstacles
                .iter()
                .filter_map(|&n| {
                    let x = ev.summary(m, smallest, n);
                    (x.cost.n > 0).then_some((n as f64, x.cost.mean))
                })
                .collect(),
            marked: Vec::new(),
        })
        .collect();
    lines(
        &out.join("cost_vs_moving_obstacles"),
        &Labels {
            title: &format!("{t}: average cost of successful episodes at K = {smallest}"),
            x: "moving obstacles",
            y: "episode cost",
        },
        &moving_series,
    )?;
    draw_example_figures(task, ev, scene, out)
}

/// The held-out example (predicted against MPPI's controls) and both methods' paths on
/// the first evaluation map.
fn draw_example_figures(task: Task, ev: &Evaluation, scene: Scene, out: &Path) -> Result<()> {
    let t = task.name();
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
            &out.join(format!("predicted_vs_mppi_u{d}")),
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
                    name: "transformer prediction".into(),
                    points: pick(&ev.predicted),
                    marked: Vec::new(),
                },
            ],
        )?;
    }
    let mut map = scene.with_title(format!(
        "{t}: both methods on evaluation map 0, K = {smallest}"
    ));
    if let Some((_, path)) = ev.trajectories.first() {
        map = map.with_start(path[0]);
    }
    for (m, path) in &ev.trajectories {
        map = map.with_path(m.name().into(), path.clone());
    }
    draw_scene(&map, &out.join("trajectories"))?;
    Ok(())
}

/// report.md: the verdicts, the tables, the figures and the files.
/// One section of the report: per setting and method the outcomes, then the paired
/// comparison.
fn report_table(r: &mut String, ev: &Evaluation, title: &str, rows: &[(usize, usize)]) {
    let _ = writeln!(r, "## {title}\n");
    let _ = writeln!(
        r,
        "| K | moving | method | success | collisions | cost (successful) | steps (successful) | inference ms/step | MPPI ms/step | rejected proposals |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|---|");
    for &(k, n) in rows {
        for m in Method::BOTH {
            let x = ev.summary(m, k, n);
            let _ = writeln!(
                r,
                "| {k} | {n} | {} | {} | {} | {} | {} | {:.3} | {:.3} | {} |",
                m.name(),
                fmt_rate(&x.rate),
                x.collisions,
                fmt_ci(&x.cost, 1),
                fmt_ci(&x.steps, 1),
                x.inference_ms,
                x.mppi_ms,
                x.rejected
            );
        }
    }
    let _ = writeln!(r, "\nPaired, TransformerMPPI − MPPI:\n");
    let _ = writeln!(r, "| K | moving | cost | steps |");
    let _ = writeln!(r, "|---|---|---|---|");
    for &(k, n) in rows {
        let c = ev.paired(k, n, |x| x.cost);
        let st = ev.paired(k, n, |x| x.steps as f64);
        let _ = writeln!(
            r,
            "| {k} | {n} | {} | {} |",
            fmt_paired(&c, 1),
            fmt_paired(&st, 1)
        );
    }
    let _ = writeln!(r);
}

/// The report's figures, with their captions.
fn report_figures(r: &mut String) {
    let _ = writeln!(r, "## Figures\n");
    for (file, caption) in [
        (
            "cost_vs_samples_box.png",
            "Cost of successful episodes against K (box plot)",
        ),
        (
            "cost_vs_samples_bars.png",
            "Average cost of successful episodes against K",
        ),
        (
            "steps_vs_samples_bars.png",
            "Average steps of successful episodes against K",
        ),
        ("cost_per_episode.png", "Cost per episode at the smallest K"),
        (
            "steps_per_episode.png",
            "Steps per episode at the smallest K",
        ),
        (
            "cost_vs_moving_obstacles.png",
            "Average cost against the number of moving obstacles",
        ),
        (
            "predicted_vs_mppi_u0.png",
            "Predicted against MPPI controls, first control",
        ),
        (
            "predicted_vs_mppi_u1.png",
            "Predicted against MPPI controls, second control",
        ),
        ("trajectories.png", "Both methods on one held-out map"),
    ] {
        let _ = writeln!(r, "### {caption}\n\n![{caption}]({file})\n");
    }
}

fn write_report(
    task: Task,
    model: &TrainedModel,
    ev: &Evaluation,
    out: &Path,
    seconds: f64,
) -> Result<()> {
    let e = &ev.episodes;
    let s = &ev.settings;
    let smallest = s.smallest_samples();
    let samples = sweep_samples(s);
    let t = task.name();
    // The report.
    let mut r = String::new();
    let _ = writeln!(r, "# TransformerMPPI against MPPI: {t}\n");
    let learned: Vec<&EpisodeResult> = e
        .iter()
        .filter(|x| x.method == Method::TransformerMppi)
        .collect();
    let proposals: usize = learned.iter().map(|x| x.steps).sum();
    let rejected: usize = learned.iter().map(|x| x.rejected_proposals).sum();
    if rejected > 0 {
        let share = rejected as f64 / proposals.max(1) as f64;
        let _ = writeln!(
            r,
            "**{}: {rejected} of the transformer's {proposals} proposals ({:.1}%) were not finite and were replaced by MPPI's previous plan{}.**\n",
            if 2 * rejected > proposals {
                "Warning, this is not TransformerMPPI"
            } else {
                "Note"
            },
            100.0 * share,
            if 2 * rejected > proposals {
                ": most steps ran plain MPPI, so the TransformerMPPI rows below are MPPI's"
            } else {
                ""
            }
        );
    }
    let _ = writeln!(
        r,
        "Model `{}` ({} encoder + {} decoder layers, d = {}, trained {} epochs, best validation loss {:.5} vs {:.5} for predicting the mean). \
         {} held-out maps (seeds {}…{}), the same maps for both methods; {} episodes in all, {:.0} s on this machine with the episodes run in parallel \
         (so the per-step times include contention between them).\n",
        model.dir.display(),
        model.card.model.encoder_layers,
        model.card.model.decoder_layers,
        model.card.model.d_model,
        model.card.epochs_run,
        model.card.best_validation_loss,
        model.card.mean_baseline_loss,
        s.episodes,
        EVALUATION_SEED_BASE,
        EVALUATION_SEED_BASE + s.episodes as u64 - 1,
        e.len(),
        seconds
    );
    let _ = writeln!(
        r,
        "Costs and steps are averaged over successful episodes (the study's convention) with 95% Student-t intervals; success rates carry Wilson 95% intervals; the paired column compares TransformerMPPI − MPPI over the episodes where both succeeded (negative: TransformerMPPI is lower).\n"
    );
    let sweep: Vec<(usize, usize)> = samples.iter().map(|&k| (k, 0)).collect();
    let moving: Vec<(usize, usize)> = s.moving_obstacles.iter().map(|&n| (smallest, n)).collect();
    // The plain verdict per setting: success rate, then paired cost and steps.
    let _ = writeln!(r, "## Summary: TransformerMPPI against MPPI\n");
    let mut all = sweep.clone();
    all.extend(moving.iter().filter(|m| m.1 != 0));
    for &(k, n) in &all {
        let a = ev.summary(Method::TransformerMppi, k, n).rate;
        let b = ev.summary(Method::Mppi, k, n).rate;
        let success = match a.successes.cmp(&b.successes) {
            std::cmp::Ordering::Greater => "more successes",
            std::cmp::Ordering::Less => "fewer successes",
            std::cmp::Ordering::Equal => "as many successes",
        };
        let _ = writeln!(
            r,
            "- K = {k}, {n} moving: {success} ({}/{} vs {}/{}); cost {}; steps {}.",
            a.successes,
            a.n,
            b.successes,
            b.n,
            ev.paired(k, n, |x| x.cost).verdict(),
            ev.paired(k, n, |x| x.steps as f64).verdict()
        );
    }
    let _ = writeln!(
        r,
        "\n(\"Lower\"/\"higher\" need the paired 95% interval to exclude zero; with few pairs most differences are not significant.)\n"
    );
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
    report_figures(&mut r);
    let _ = writeln!(
        r,
        "## Files\n\n`episodes.csv` (every episode), `by_samples.csv`, `by_moving.csv`, `paired.csv`, `per_episode.csv`, `predicted_vs_mppi.csv`, `trajectories.csv`, `settings.json`."
    );
    write_atomic(&out.join("report.md"), r.as_bytes())?;
    Ok(())
}
