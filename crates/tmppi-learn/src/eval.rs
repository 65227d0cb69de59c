//! The study's evaluation: MPPI against TransformerMPPI on held-out maps, the same maps
//! for both, over a sweep of sample counts and of moving obstacles.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tmppi::{Dynamics, Mppi, MppiConfig, Real, Status, WarmStart};
use tmppi_envs::EnvError;
use tmppi_envs::episode::{Env, EpisodeOutcome, Observer, Policy, StepRecord, run_episode};

use crate::LearnError;
use crate::collect::collect_map;
use crate::dataset::EVALUATION_SEED_BASE;
use crate::stats::{MeanCi, Paired, Rate};
use crate::train::TrainedModel;
use crate::warm_start::{TransformerMppi, TransformerWarmStart};

/// The two methods compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Method {
    /// MPPI warm-started from its previous plan (the study's baseline).
    #[serde(rename = "MPPI")]
    Mppi,
    /// The transformer proposes the mean, one MPPI iteration refines it.
    #[serde(rename = "TransformerMPPI")]
    TransformerMppi,
}

impl Method {
    /// Both, baseline first.
    pub const BOTH: [Method; 2] = [Method::Mppi, Method::TransformerMppi];

    /// The name in tables.
    pub fn name(self) -> &'static str {
        match self {
            Method::Mppi => "MPPI",
            Method::TransformerMppi => "TransformerMPPI",
        }
    }
}

/// What an evaluation runs (a profile's `eval` section; every field is required there).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSettings {
    /// Episodes (held-out maps) per setting.
    pub episodes: usize,
    /// The sample counts K of the sweep (the smallest is used for the other figures).
    pub samples: Vec<usize>,
    /// The numbers of moving obstacles of the second sweep.
    pub moving_obstacles: Vec<usize>,
}

impl Default for EvalSettings {
    fn default() -> Self {
        Self {
            episodes: 10,
            samples: vec![50, 100, 200, 300, 400, 500],
            moving_obstacles: vec![0, 3, 6, 9, 12, 15],
        }
    }
}

impl EvalSettings {
    /// Checks the fields.
    pub fn validate(&self) -> Result<(), LearnError> {
        let bad = |field: &str, reason: &str| {
            Err(LearnError::InvalidConfig {
                field: format!("eval.{field}"),
                reason: reason.into(),
            })
        };
        if self.episodes == 0 {
            return bad("episodes", "must be at least 1");
        }
        if self.samples.is_empty() || self.samples.contains(&0) {
            return bad(
                "samples",
                "must list at least one sample count, none of them 0",
            );
        }
        Ok(())
    }

    /// The smallest K.
    pub fn smallest_samples(&self) -> usize {
        self.samples.iter().copied().min().unwrap_or(1)
    }
}

/// One evaluation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The map's seed.
    pub seed: u64,
    /// Index of the map among the evaluation maps.
    pub episode: usize,
    /// The method.
    pub method: Method,
    /// K.
    pub samples: usize,
    /// Moving obstacles.
    pub moving_obstacles: usize,
    /// Whether it succeeded.
    pub success: bool,
    /// Whether it ended in a collision.
    pub collision: bool,
    /// Steps executed.
    pub steps: usize,
    /// Episode cost.
    pub cost: f64,
    /// Mean model inference time per step (ms; 0 for MPPI).
    pub inference_ms: f64,
    /// Mean MPPI time per step, inference excluded (ms).
    pub mppi_ms: f64,
    /// Steps whose learned proposal was not finite and was replaced by the previous
    /// plan ([`tmppi::Status::WarmStartRejected`]; always 0 for MPPI).
    pub rejected_proposals: usize,
}

/// Something that knows how long its last model inference took.
pub trait InferenceTime {
    /// The last step's inference time (zero without a model).
    fn inference_time(&self) -> Duration;
}

impl<D, C, W: WarmStart> InferenceTime for Mppi<D, C, W> {
    fn inference_time(&self) -> Duration {
        Duration::ZERO
    }
}

impl<E: Env> InferenceTime for TransformerMppi<E> {
    fn inference_time(&self) -> Duration {
        self.mppi().warm_start().last_inference()
    }
}

/// Sums inference time, counts rejected proposals and records positions per step.
#[derive(Default)]
struct Timer {
    inference: Duration,
    rejected: usize,
    path: Vec<[Real; 2]>,
}

impl<E: Env, P: Policy<E> + InferenceTime> Observer<E, P> for Timer {
    fn on_start(&mut self, env: &E) {
        self.path.push([env.state()[0], env.state()[1]]);
    }
    fn on_plan(&mut self, _index: usize, _env: &E, policy: &P) {
        self.inference += policy.inference_time();
        self.rejected += usize::from(policy.solution().status == Status::WarmStartRejected);
    }
    fn on_step(&mut self, _record: &StepRecord<'_>, env: &E) {
        self.path.push([env.state()[0], env.state()[1]]);
    }
}

/// A job of the evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Job {
    samples: usize,
    moving: usize,
    episode: usize,
    method: Method,
}

/// Builds the env of a map: `(seed, moving obstacles)`.
pub trait EnvFactory<E>: Fn(u64, usize) -> Result<E, EnvError> + Sync {}
impl<E, F: Fn(u64, usize) -> Result<E, EnvError> + Sync> EnvFactory<E> for F {}

fn run_job<E: Env>(
    job: Job,
    make_env: &impl EnvFactory<E>,
    mppi: &MppiConfig,
    model: &TrainedModel,
) -> Result<(EpisodeResult, Vec<[Real; 2]>), LearnError> {
    let seed = EVALUATION_SEED_BASE + job.episode as u64;
    let mut env = make_env(seed, job.moving)?;
    let config = MppiConfig {
        samples: job.samples,
        ..mppi.clone()
    };
    let mut timer = Timer::default();
    let outcome: EpisodeOutcome = match job.method {
        Method::Mppi => {
            let mut p = Mppi::new(
                config.clone(),
                env.dynamics(),
                env.planning_cost(config.horizon),
            )?;
            Policy::<E>::reset(&mut p, seed);
            run_episode(&mut env, &mut p, &mut [&mut timer])?
        }
        Method::TransformerMppi => {
            let mut p = TransformerMppi::new(&env, config, model)?;
            Policy::<E>::reset(&mut p, seed);
            run_episode(&mut env, &mut p, &mut [&mut timer])?
        }
    };
    let steps = outcome.steps.max(1) as f64;
    let inference_ms = timer.inference.as_secs_f64() * 1e3 / steps;
    Ok((
        EpisodeResult {
            seed,
            episode: job.episode,
            method: job.method,
            samples: job.samples,
            moving_obstacles: job.moving,
            success: outcome.success(),
            collision: outcome.collision(),
            steps: outcome.steps,
            cost: outcome.cost,
            inference_ms,
            mppi_ms: (outcome.mean_planning_ms() - inference_ms).max(0.0),
            rejected_proposals: timer.rejected,
        },
        timer.path,
    ))
}

/// Everything an evaluation produces.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    /// The settings.
    pub settings: EvalSettings,
    /// Every episode.
    pub episodes: Vec<EpisodeResult>,
    /// The path of each method on the first map at the smallest K, no moving obstacles.
    pub trajectories: Vec<(Method, Vec<[Real; 2]>)>,
    /// One held-out example (first evaluation map, step `predicted_step`): the
    /// transformer's prediction and MPPI's plan for the same history, H × m each.
    pub predicted: Vec<Real>,
    /// MPPI's plan for that history.
    pub mppi_plan: Vec<Real>,
    /// The step of that example.
    pub predicted_step: usize,
    /// m.
    pub control_dim: usize,
}

/// One method in one setting (K, moving obstacles), in numbers: computed here, once,
/// and only rendered by the command line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SettingSummary {
    /// Successes, with the Wilson interval.
    pub rate: Rate,
    /// Episodes that ended in a collision.
    pub collisions: usize,
    /// Cost of the successful episodes, with the t interval.
    pub cost: MeanCi,
    /// Steps of the successful episodes, with the t interval.
    pub steps: MeanCi,
    /// Mean inference time per step (ms).
    pub inference_ms: f64,
    /// Mean MPPI time per step, inference excluded (ms).
    pub mppi_ms: f64,
    /// Rejected learned proposals, summed over the episodes.
    pub rejected: usize,
}

impl Evaluation {
    /// The episodes of `method` at K = `samples` with `moving` obstacles, by episode.
    pub fn select(&self, method: Method, samples: usize, moving: usize) -> Vec<&EpisodeResult> {
        let mut v: Vec<&EpisodeResult> = self
            .episodes
            .iter()
            .filter(|r| r.method == method && r.samples == samples && r.moving_obstacles == moving)
            .collect();
        v.sort_by_key(|r| r.episode);
        v
    }

    /// The summary of `method` in one setting.
    pub fn summary(&self, method: Method, samples: usize, moving: usize) -> SettingSummary {
        let runs = self.select(method, samples, moving);
        let ok: Vec<&&EpisodeResult> = runs.iter().filter(|r| r.success).collect();
        let n = runs.len().max(1) as f64;
        SettingSummary {
            rate: Rate::of(ok.len(), runs.len()),
            collisions: runs.iter().filter(|r| r.collision).count(),
            cost: MeanCi::of(&ok.iter().map(|r| r.cost).collect::<Vec<_>>()),
            steps: MeanCi::of(&ok.iter().map(|r| r.steps as f64).collect::<Vec<_>>()),
            inference_ms: runs.iter().map(|r| r.inference_ms).sum::<f64>() / n,
            mppi_ms: runs.iter().map(|r| r.mppi_ms).sum::<f64>() / n,
            rejected: runs.iter().map(|r| r.rejected_proposals).sum(),
        }
    }

    /// The paired comparison TransformerMPPI − MPPI of `value` in one setting, over the
    /// episodes where both succeeded.
    pub fn paired(
        &self,
        samples: usize,
        moving: usize,
        value: fn(&EpisodeResult) -> f64,
    ) -> Paired {
        let side = |m| -> Vec<Option<f64>> {
            self.select(m, samples, moving)
                .iter()
                .map(|r| r.success.then(|| value(r)))
                .collect()
        };
        Paired::of(&side(Method::TransformerMppi), &side(Method::Mppi))
    }
}

/// Runs the evaluation; `progress(done, total)` after every episode.
pub fn evaluate<E: Env>(
    settings: &EvalSettings,
    mppi: &MppiConfig,
    model: &TrainedModel,
    make_env: impl EnvFactory<E>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Evaluation, LearnError> {
    settings.validate()?;
    let smallest = settings.smallest_samples();
    let mut jobs = Vec::new();
    for episode in 0..settings.episodes {
        for method in Method::BOTH {
            for &samples in &settings.samples {
                jobs.push(Job {
                    samples,
                    moving: 0,
                    episode,
                    method,
                });
            }
            for &moving in &settings.moving_obstacles {
                jobs.push(Job {
                    samples: smallest,
                    moving,
                    episode,
                    method,
                });
            }
        }
    }
    jobs.sort();
    jobs.dedup();
    let done = AtomicUsize::new(0);
    let total = jobs.len();
    progress(0, total);
    let results: Vec<(EpisodeResult, Vec<[Real; 2]>)> = jobs
        .par_iter()
        .map(|&job| {
            let r = run_job(job, &make_env, mppi, model);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            r
        })
        .collect::<Result<_, _>>()?;

    let trajectories = Method::BOTH
        .iter()
        .filter_map(|&m| {
            results
                .iter()
                .find(|(r, _)| {
                    r.method == m
                        && r.episode == 0
                        && r.samples == smallest
                        && r.moving_obstacles == 0
                })
                .map(|(_, path)| (m, path.clone()))
        })
        .collect();

    // One held-out example: MPPI (at the largest K) on the first evaluation map.
    let largest = settings.samples.iter().copied().max().unwrap_or(smallest);
    let record_config = MppiConfig {
        samples: largest,
        ..mppi.clone()
    };
    let (examples, _) = collect_map(EVALUATION_SEED_BASE, &record_config, &|seed| {
        make_env(seed, 0)
    })?;
    let c = &model.card.model;
    let step = 20.min(examples.len().saturating_sub(1));
    let (kf, hm) = (c.history * c.feature_dim, c.horizon * c.control_dim);
    let bounds = make_env(EVALUATION_SEED_BASE, 0)?
        .dynamics()
        .control_bounds();
    let predicted = TransformerWarmStart::new(model, bounds)?
        .plan_for(&examples.features[step * kf..(step + 1) * kf])
        .to_vec();
    let mut episodes: Vec<EpisodeResult> = results.into_iter().map(|(r, _)| r).collect();
    episodes.sort_by_key(|r| (r.samples, r.moving_obstacles, r.episode, r.method));
    Ok(Evaluation {
        settings: settings.clone(),
        episodes,
        trajectories,
        predicted,
        mppi_plan: examples.plans[step * hm..(step + 1) * hm].to_vec(),
        predicted_step: step,
        control_dim: c.control_dim,
    })
}
