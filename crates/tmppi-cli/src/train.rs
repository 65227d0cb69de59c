//! `tmppi train`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use tmppi_learn::dataset::Dataset;
use tmppi_learn::profile::Profile;
use tmppi_learn::train::{EpochReport, train};

use crate::plot::draw_loss_curve;

/// Options of `tmppi train`.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// The dataset folder (from `tmppi collect`).
    #[arg(long)]
    pub data: PathBuf,
    /// `quick`, `paper`, or a profile TOML file: the model size and training settings.
    #[arg(long, default_value = "quick")]
    pub profile: String,
    /// The most epochs (default: the profile's).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// The model folder (default: runs/model-TASK-PROFILE). An unfinished one resumes.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `tmppi train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    let profile = Profile::resolve(&args.profile)?;
    let data = Dataset::open(&args.data)
        .with_context(|| format!("cannot open the dataset {}", args.data.display()))?;
    let task = data.manifest.task.clone();
    let mut settings = profile.task(&task).train.clone();
    settings.epochs = args.epochs.unwrap_or(settings.epochs);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/model-{task}-{}", profile.name)));
    let bar = ProgressBar::new(settings.epochs as u64).with_style(
        ProgressStyle::with_template(
            "train {prefix} [{bar:30}] epoch {pos}/{len} {msg} ({elapsed}, ETA {eta})",
        )
        .expect("valid template"),
    );
    bar.set_prefix(task.clone());
    let mut best = f64::INFINITY;
    let outcome = train(&data, &settings, &out, &mut |r: &EpochReport| {
        best = best.min(r.validation_loss);
        bar.set_position(r.epoch as u64);
        bar.set_message(format!(
            "train {:.4} validation {:.4} best {:.4} ({:.1} s/epoch)",
            r.train_loss, r.validation_loss, best, r.seconds
        ));
    })?;
    bar.finish();
    let card = &outcome.card;
    draw_loss_curve(
        &outcome.history,
        card.mean_baseline_loss,
        card.best_epoch,
        &out.join("loss.png"),
    )?;
    draw_loss_curve(
        &outcome.history,
        card.mean_baseline_loss,
        card.best_epoch,
        &out.join("loss.svg"),
    )?;
    eprintln!(
        "{}: {} epochs{} ({:.1} s each), best validation loss {:.5} at epoch {} vs {:.5} for predicting the mean ({:.1}× lower); {} training and {} validation examples",
        out.display(),
        card.epochs_run,
        if outcome.resumed { " (resumed)" } else { "" },
        card.seconds_per_epoch,
        card.best_validation_loss,
        card.best_epoch,
        card.mean_baseline_loss,
        card.mean_baseline_loss / card.best_validation_loss,
        card.examples[0],
        card.examples[1]
    );
    Ok(())
}
