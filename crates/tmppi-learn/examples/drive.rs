//! Drive one navigation episode with a trained model, its plan a candidate beside MPPI's
//! own (the learned warm start of the study's reproduction):
//!
//! ```sh
//! cargo run --release --bin tmppi -- reproduce --task nav2d --profile quick
//! cargo run --release -p tmppi-learn --example drive -- runs/reproduce-quick/nav2d/model-teacher 1000000 50
//! ```
//!
//! The arguments are the model folder, the map's seed (default 1000000, the first
//! held-out map) and K (default 50). `tmppi run --method Teacher-TMPPI+candidate
//! --teacher-model DIR` does the same with a picture and files.

use std::error::Error;
use std::path::Path;

use tmppi::Controller;
use tmppi_envs::episode::{Env, run_episode};
use tmppi_envs::nav2d::{NavConfig, NavEnv};
use tmppi_learn::train::TrainedModel;
use tmppi_learn::warm_start::{LearnedMppi, Proposal};

fn main() -> Result<(), Box<dyn Error + Send + Sync>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(dir) = args.first() else {
        return Err("usage: drive MODEL_DIR [SEED] [K]".into());
    };
    let seed: u64 = args.get(1).map_or(Ok(1_000_000), |s| s.parse())?;
    let samples: usize = args.get(2).map_or(Ok(50), |s| s.parse())?;
    // Every file of the model is checked against its checksum as it loads.
    let model = TrainedModel::load(Path::new(dir))?;
    let mut env = NavEnv::new(NavConfig::default(), seed)?;
    let config = tmppi::MppiConfig {
        samples,
        ..env.default_mppi()
    };
    // Refuses a model of another task, feature layout or horizon.
    let mut policy = LearnedMppi::new(&env, config, &model, Proposal::Candidate)?;
    policy.reset(seed);
    let outcome = run_episode(&mut env, &mut policy, &mut [])?;
    println!(
        "map {seed}, K = {samples}: {:?} after {} steps, cost {:.1}, {:.4} ms per step",
        outcome.termination,
        outcome.steps,
        outcome.cost,
        outcome.mean_planning_ms()
    );
    Ok(())
}
