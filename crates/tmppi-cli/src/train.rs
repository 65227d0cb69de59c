//! `tmppi train`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use tmppi_learn::dataset::Dataset;
use tmppi_learn::profile::Profile;
use tmppi_learn::train::{EpochReport, TrainEvent, TrainOutcome, TrainRun, train};

use crate::charts::{Labels, LineSeriesData, lines};
use crate::check_counts;

/// `tmppi train` as a job: a model trained on datasets of any task. Plain data (see
/// [`crate::jobs`]); [`TrainJob::run`] resolves the profile `self.profile` names,
/// [`TrainJob::run_with`] takes a profile the caller made.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainJob {
    /// The dataset folder (from `tmppi collect`); repeat it to train on the union of
    /// several (DAgger rounds, on disjoint maps; the first one's normalisers are used).
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// `quick`, `paper`, or a profile TOML file: the model size and training settings.
    #[arg(long, default_value = "quick")]
    pub profile: String,
    /// The most epochs (default: the profile's).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse_positive)]
    pub epochs: Option<usize>,
    /// The model folder (default: runs/model-TASK-PROFILE). An unfinished one resumes.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl Default for TrainJob {
    fn default() -> Self {
        Self {
            data: Vec::new(),
            profile: "quick".into(),
            epochs: None,
            out: None,
        }
    }
}

impl TrainJob {
    /// Trains with the settings of the profile `self.profile` names; returns the model
    /// folder.
    pub fn run(&self) -> Result<PathBuf> {
        self.run_with(&Profile::resolve(&self.profile)?)
    }

    /// Trains with the settings of `profile` for the datasets' task; returns the model
    /// folder.
    pub fn run_with(&self, profile: &Profile) -> Result<PathBuf> {
        check_counts(&[("epochs", self.epochs)])?;
        if self.data.is_empty() {
            anyhow::bail!("data: give at least one dataset folder");
        }
        train_with(self, profile)
    }
}

fn train_with(args: &TrainJob, profile: &Profile) -> Result<PathBuf> {
    let parts = args
        .data
        .iter()
        .map(|d| {
            Dataset::open(d).with_context(|| format!("cannot open the dataset {}", d.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let data = Dataset::aggregate(parts)?;
    let task = data.manifest.task.clone();
    let teacher = data.manifest.teacher.is_some();
    let mut settings = profile.task(&task)?.train_settings(teacher)?.clone();
    settings.epochs = args.epochs.unwrap_or(settings.epochs);
    let out = args.out.clone().unwrap_or_else(|| {
        let suffix = if teacher { "-teacher" } else { "" };
        PathBuf::from(format!("runs/model-{task}-{}{suffix}", profile.name))
    });
    let bar = ProgressBar::new(settings.epochs as u64).with_style(
        ProgressStyle::with_template(
            "train {prefix} [{bar:30}] epoch {pos}/{len} {msg} ({elapsed}, ETA {eta})",
        )
        .expect("valid template"),
    );
    bar.set_prefix(task.clone());
    let mut best = f64::INFINITY;
    let mut last_epoch = String::new();
    let outcome = train(&data, &settings, &out, &mut |e: TrainEvent| match e {
        TrainEvent::Batch(b) => {
            let eta = (b.batches - b.done) as f64 * settings.batch_size as f64
                / b.examples_per_second.max(1e-9);
            bar.set_message(format!(
                "{last_epoch}epoch {}: batch {}/{}, {:.0} examples/s, {eta:.0} s to its end",
                b.epoch, b.done, b.batches, b.examples_per_second
            ));
        }
        TrainEvent::Epoch(r) => {
            best = best.min(r.validation_loss);
            bar.set_position(r.epoch as u64);
            last_epoch = format!(
                "train {:.4} validation {:.4} best {:.4} ({:.1} s/epoch); ",
                r.train_loss, r.validation_loss, best, r.seconds
            );
            bar.set_message(last_epoch.clone());
        }
    })?;
    bar.finish();
    let card = &outcome.card;
    if outcome.run == TrainRun::AlreadyDone {
        // A call stopped once the card was written (Ctrl-C in Python, a kill) can leave
        // the pictures undrawn: drawn now, as that call would have.
        if ["png", "svg"]
            .iter()
            .any(|e| !out.join("loss").with_extension(e).exists())
        {
            draw_loss(&out, &outcome)?;
        }
        eprintln!(
            "{}: already done: the model is finished (best validation loss {:.5} at epoch {}), every file verified",
            out.display(),
            card.best_validation_loss,
            card.best_epoch
        );
        return Ok(out);
    }
    draw_loss(&out, &outcome)?;
    eprintln!(
        "{}: {} epochs{} ({:.1} s each), best validation loss {:.5} at epoch {} vs {:.5} for predicting the mean ({}); {} training and {} validation examples",
        out.display(),
        card.epochs_run,
        if outcome.run == TrainRun::Resumed {
            " (resumed)"
        } else {
            ""
        },
        card.seconds_per_epoch,
        card.best_validation_loss,
        card.best_epoch,
        card.mean_baseline_loss,
        if card.best_validation_loss < card.mean_baseline_loss {
            format!(
                "{:.2}× lower",
                card.mean_baseline_loss / card.best_validation_loss
            )
        } else {
            "not better than the mean".to_string()
        },
        card.examples[0],
        card.examples[1]
    );
    Ok(out)
}

/// `loss.png` and `loss.svg`: the training and validation losses per epoch, the kept
/// weights marked, against predicting the mean.
fn draw_loss(out: &Path, outcome: &TrainOutcome) -> Result<()> {
    let card = &outcome.card;
    let h = &outcome.history;
    let epoch_points =
        |f: fn(&EpochReport) -> f64| h.iter().map(|r| (r.epoch as f64, f(r))).collect::<Vec<_>>();
    let kept: Vec<(f64, f64)> = h
        .iter()
        .filter(|r| r.epoch == card.best_epoch)
        .map(|r| (r.epoch as f64, r.validation_loss))
        .collect();
    let last = h.len().max(1) as f64;
    lines(
        &out.join("loss"),
        &Labels {
            title: "Training: Huber loss on normalised controls (× = kept weights)",
            x: "epoch",
            y: "loss",
        },
        &[
            LineSeriesData {
                name: "training (with dropout)".into(),
                points: epoch_points(|r| r.train_loss),
                marked: Vec::new(),
            },
            LineSeriesData {
                name: "validation".into(),
                points: epoch_points(|r| r.validation_loss),
                marked: kept,
            },
            LineSeriesData {
                name: "validation, predicting the mean".into(),
                points: vec![
                    (1.0, card.mean_baseline_loss),
                    (last, card.mean_baseline_loss),
                ],
                marked: Vec::new(),
            },
        ],
    )
}
