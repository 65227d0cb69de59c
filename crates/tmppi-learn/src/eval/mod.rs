//! The study's evaluation: MPPI against TransformerMPPI and the learned variants on
//! held-out maps, the same maps and noise seeds for every method, over a sweep of
//! sample counts and of moving obstacles, and MPPI given the best learned variant's
//! wall-clock per step.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tmppi::{Dynamics, MppiConfig, Real, Status};
use tmppi_envs::EnvError;
use tmppi_envs::episode::{
    Env, EpisodeOutcome, Observer, Policy, StepRecord, Termination, run_episode,
};

use crate::LearnError;
use crate::collect::collect_map;
use crate::dataset::EVALUATION_SEED_BASE;
use crate::method::{BoxedPolicy, Method};
use crate::train::{Labels, TrainedModel};
use crate::warm_start::{LearnedWarmStart, Proposal};

mod summary;
mod timing;

pub use summary::{FrontPoint, GapClosed, SettingSummary};
pub use timing::{TIMING_ROUNDS, TIMING_STEPS, TIMING_THREAD, median};

/// The models an evaluation compares: the study's, and optionally the teacher's.
pub struct Models<'a> {
    /// The study's model.
    pub study: &'a TrainedModel,
    /// The teacher's model (its methods are left out without it).
    pub teacher: Option<&'a TrainedModel>,
}

impl Models<'_> {
    /// The model of a role, if given.
    pub fn get(&self, role: Labels) -> Option<&TrainedModel> {
        match role {
            Labels::Collector => Some(self.study),
            Labels::Teacher => self.teacher,
        }
    }

    /// Checks that each model was trained on the labels of its role (the study's model
    /// on the study's, the teacher's on the teacher's): swapped or misplaced models are
    /// an error naming the folder.
    pub fn check_roles(&self) -> Result<(), LearnError> {
        for (role, model) in [
            (Labels::Collector, Some(self.study)),
            (Labels::Teacher, self.teacher),
        ] {
            let Some(model) = model else { continue };
            if model.card.labels != role {
                return Err(LearnError::InvalidConfig {
                    field: role.model_argument().into(),
                    reason: format!(
                        "{} was trained on {}, but this role needs a model trained on {}",
                        model.dir.display(),
                        model.card.labels.describe(),
                        role.describe()
                    ),
                });
            }
        }
        Ok(())
    }

    /// The methods these models allow, in table order; the compute-matched MPPI last.
    pub fn methods(&self) -> Vec<Method> {
        Method::ALL
            .into_iter()
            .filter(|m| m.learned().is_none_or(|(role, _)| self.get(role).is_some()))
            .collect()
    }

    /// The learned method MPPI is given the time of: the teacher's candidate variant, or
    /// the study model's without a teacher.
    pub fn best(&self) -> Method {
        match self.teacher {
            Some(_) => Method::TeacherCandidate,
            None => Method::TransformerCandidate,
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
    /// Further K at which every method runs without moving obstacles, for the
    /// cost–time front only (the sweeps' smallest K stays the smallest of `samples`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub front_samples: Vec<usize>,
    /// Further K at which MPPI and MPPI+shift run without moving obstacles: their
    /// fronts, up to the learned variants' times per step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub baseline_ladder: Vec<usize>,
    /// The first held-out map's seed (default [`EVALUATION_SEED_BASE`]); the maps
    /// must not reach the training maps' seeds.
    #[serde(default = "default_first_seed")]
    pub first_seed: u64,
}

fn default_first_seed() -> u64 {
    EVALUATION_SEED_BASE
}

impl Default for EvalSettings {
    fn default() -> Self {
        Self {
            episodes: 10,
            samples: vec![50, 100, 200, 300, 400, 500],
            moving_obstacles: vec![0, 3, 6, 9, 12, 15],
            front_samples: Vec::new(),
            baseline_ladder: Vec::new(),
            first_seed: EVALUATION_SEED_BASE,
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
        if self.front_samples.contains(&0) || self.baseline_ladder.contains(&0) {
            return bad("front_samples", "sample counts must be at least 1");
        }
        let training = crate::dataset::TRAINING_SEED_BASE
            ..crate::dataset::TRAINING_SEED_BASE + crate::dataset::MAX_TRAINING_MAPS as u64;
        let episodes = self.episodes as u64;
        let Some(last) = self.first_seed.checked_add(episodes - 1) else {
            return Err(LearnError::InvalidConfig {
                field: "eval.first_seed".into(),
                reason: format!(
                    "{} with {episodes} episodes overflows: the held-out maps' seeds \
                     first_seed .. first_seed + episodes - 1 must fit in u64 (at most \
                     2^64 - 1 = {}); with {episodes} episodes choose a first seed of at most {}",
                    self.first_seed,
                    u64::MAX,
                    u64::MAX - (episodes - 1)
                ),
            });
        };
        match last {
            last if last < training.start || self.first_seed >= training.end => Ok(()),
            _ => Err(LearnError::InvalidConfig {
                field: "eval.first_seed".into(),
                reason: format!(
                    "the held-out maps {}..{} would reach the training maps' seeds {}..{}; \
                     choose a first seed of at least {} (or below)",
                    self.first_seed,
                    self.first_seed.saturating_add(self.episodes as u64),
                    training.start,
                    training.end,
                    training.end
                ),
            }),
        }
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
    /// K of the setting.
    pub samples: usize,
    /// Moving obstacles.
    pub moving_obstacles: usize,
    /// K the planner ran with: the setting's, but for the compute-matched MPPI.
    pub planner_samples: usize,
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
    /// Learned proposals that were not finite: as the mean, replaced by the previous plan
    /// ([`tmppi::Status::WarmStartRejected`]); as a candidate, skipped
    /// ([`tmppi::Solution::rejected_candidates`]). Always 0 for MPPI.
    pub rejected_proposals: usize,
    /// Steps whose sampling was centred on MPPI's previous plan, on that plan shifted,
    /// and on the learned plan.
    pub seeded_previous: usize,
    /// See `seeded_previous`.
    pub seeded_shifted: usize,
    /// See `seeded_previous`.
    pub seeded_learned: usize,
}

/// An episode's trace: its inference time summed, its rejected proposals and the seeds
/// of its sampling counted, and the positions it passed through.
struct EpisodeTrace {
    method: Method,
    inference: Duration,
    rejected: usize,
    /// Steps seeded by the previous plan, the shifted plan, the learned plan.
    seeded: [usize; 3],
    path: Vec<[Real; 2]>,
}

impl<E: Env> Observer<E, BoxedPolicy<E>> for EpisodeTrace {
    fn on_start(&mut self, env: &E) {
        self.path.push(env.position());
    }
    fn on_plan(&mut self, _index: usize, _env: &E, policy: &BoxedPolicy<E>) {
        self.inference += policy.inference_time();
        let s = policy.solution();
        let rejected = s.status == Status::WarmStartRejected;
        self.rejected += usize::from(rejected) + s.rejected_candidates;
        // What the plan the step sampled around was (see the warm starts' candidates).
        let seed = match (self.method.learned(), s.chosen_candidate) {
            (Some((_, Proposal::Replace)), _) if !rejected => 2,
            (None, 0) | (Some((_, Proposal::Replace)), _) => 0,
            (_, chosen) => chosen.min(2),
        };
        self.seeded[seed] += 1;
    }
    fn on_step(&mut self, _record: &StepRecord<'_>, env: &E) {
        self.path.push(env.position());
    }
    fn stop(&mut self) -> bool {
        crate::interrupt::requested()
    }
}

/// A job of the evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Job {
    samples: usize,
    moving: usize,
    episode: usize,
    method: Method,
    /// K the planner runs with.
    planner_samples: usize,
    /// The map's seed.
    seed: u64,
}

/// Builds the env of a map: `(seed, moving obstacles)`.
pub trait EnvFactory<E>: Fn(u64, usize) -> Result<E, EnvError> + Sync {}
impl<E, F: Fn(u64, usize) -> Result<E, EnvError> + Sync> EnvFactory<E> for F {}

/// An episode's result and the path driven.
type Driven = (EpisodeResult, Vec<[Real; 2]>);

/// Runs `policy` through an episode of `env` for `job`.
fn run_policy<E: Env>(
    job: Job,
    seed: u64,
    env: &mut E,
    mut policy: BoxedPolicy<E>,
) -> Result<Driven, LearnError> {
    let mut trace = EpisodeTrace {
        method: job.method,
        inference: Duration::ZERO,
        rejected: 0,
        seeded: [0; 3],
        path: Vec::new(),
    };
    policy.reset(seed);
    let outcome: EpisodeOutcome = run_episode(env, &mut policy, &mut [&mut trace])?;
    // Stopped on request ([`EpisodeTrace`] asks after every step): not a result.
    crate::interrupt::check()?;
    let steps = outcome.steps.max(1) as f64;
    let inference_ms = trace.inference.as_secs_f64() * 1e3 / steps;
    let result = EpisodeResult {
        seed,
        episode: job.episode,
        method: job.method,
        samples: job.samples,
        moving_obstacles: job.moving,
        planner_samples: job.planner_samples,
        success: outcome.success(),
        collision: outcome.collision(),
        steps: outcome.steps,
        cost: outcome.cost,
        inference_ms,
        mppi_ms: (outcome.mean_planning_ms() - inference_ms).max(0.0),
        rejected_proposals: trace.rejected,
        seeded_previous: trace.seeded[0],
        seeded_shifted: trace.seeded[1],
        seeded_learned: trace.seeded[2],
    };
    Ok((result, trace.path))
}

/// The env of `job`'s map and the policy of its method on it.
fn job_policy<E: Env>(
    job: Job,
    make_env: &impl EnvFactory<E>,
    mppi: &MppiConfig,
    models: &Models<'_>,
) -> Result<(E, BoxedPolicy<E>), LearnError> {
    let env = make_env(job.seed, job.moving)?;
    let config = MppiConfig {
        samples: job.planner_samples,
        ..mppi.clone()
    };
    let model = job
        .method
        .learned()
        .and_then(|(labels, _)| models.get(labels));
    let policy = job.method.policy(&env, config, model)?;
    Ok((env, policy))
}

fn run_job<E: Env>(
    job: Job,
    make_env: &impl EnvFactory<E>,
    mppi: &MppiConfig,
    models: &Models<'_>,
) -> Result<Driven, LearnError> {
    let (mut env, policy) = job_policy(job, make_env, mppi, models)?;
    run_policy(job, job.seed, &mut env, policy)
}

/// The mean time of `policy`'s decisions ([`Policy::act`]) over up to [`TIMING_STEPS`]
/// steps of the episode of `seed` in `env`, the first (cold) one left out (ms); a stop
/// request ([`crate::interrupt`]) is answered before every decision, outside the timed
/// span.
fn time_decisions<E: Env>(
    seed: u64,
    env: &mut E,
    mut policy: BoxedPolicy<E>,
) -> Result<f64, LearnError> {
    policy.reset(seed);
    let (mut total, mut timed) = (Duration::ZERO, 0u32);
    let mut control = Vec::new();
    for step in 0..TIMING_STEPS {
        crate::interrupt::check()?;
        let started = std::time::Instant::now();
        control.clear();
        control.extend_from_slice(policy.act(env)?);
        if step > 0 {
            total += started.elapsed();
            timed += 1;
        }
        if env.step(&control).termination != Termination::Running {
            break;
        }
    }
    Ok(total.as_secs_f64() * 1e3 / f64::from(timed.max(1)))
}

/// Everything an evaluation produces.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    /// The settings.
    pub settings: EvalSettings,
    /// The methods compared, in table order.
    pub methods: Vec<Method>,
    /// Every episode.
    pub episodes: Vec<EpisodeResult>,
    /// The path of each method on the first map at the smallest K, no moving obstacles.
    pub trajectories: Vec<(Method, Vec<[Real; 2]>)>,
    /// One held-out example (first evaluation map, step `predicted_step`): the
    /// transformer's prediction and MPPI's plan for the same history, H × m each.
    pub predicted: Vec<Real>,
    /// MPPI's plan for that history.
    pub mppi_plan: Vec<Real>,
    /// That history: the model's input window, k × F.
    pub predicted_input: Vec<Real>,
    /// The step of that example.
    pub predicted_step: usize,
    /// Which model made the prediction: `teacher` when there is a teacher's model, else
    /// `study`.
    pub predicted_by: String,
    /// m.
    pub control_dim: usize,
    /// F, the features per step of the model's window.
    pub feature_dim: usize,
    /// The compute-matched comparison: the learned method, its time per step and the K
    /// MPPI and MPPI+shift were given for the same time.
    pub compute_match: ComputeMatch,
    /// Every method's time per step at every K it ran without moving obstacles.
    pub step_times: Vec<StepTime>,
}

/// How the compute-matched baselines' sample counts were chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ComputeMatch {
    /// The learned method whose time the baselines are given.
    pub method: Method,
    /// Its time per step (ms, the whole decision) at the smallest K: the median of its
    /// rounds ([`TIMING_ROUNDS`]).
    pub method_ms: f64,
    /// The fastest and the slowest of those rounds (ms).
    #[serde(default)]
    pub method_spread_ms: [f64; 2],
    /// MPPI's matched K (`MPPI-compute-matched`).
    pub mppi: MatchedK,
    /// MPPI+shift's matched K (`MPPI+shift-compute-matched`).
    pub shift: MatchedK,
}

/// The largest K whose time per step fits a budget, and that time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MatchedK {
    /// K (the smallest of the sweeps where none fits).
    pub samples: usize,
    /// Its time per step (ms, the median of its rounds).
    pub ms: f64,
    /// The fastest and the slowest of those rounds (ms).
    #[serde(default)]
    pub spread_ms: [f64; 2],
    /// Whether it fits the budget: false when not even the smallest K does, and the
    /// baseline then runs slower than the learned method.
    #[serde(default = "fits_by_default")]
    pub fits: bool,
}

/// Evaluations written before [`MatchedK::fits`] floored the K to one that fit.
fn fits_by_default() -> bool {
    true
}

/// The time per step of a method at one K, without moving obstacles (one thread,
/// undisturbed, the whole decision): a point of the cost–time front.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepTime {
    /// The method.
    pub method: Method,
    /// K.
    pub samples: usize,
    /// Milliseconds per step: the median of its rounds ([`TIMING_ROUNDS`]).
    pub ms: f64,
    /// The fastest and the slowest of its rounds (ms).
    #[serde(default)]
    pub spread_ms: [f64; 2],
    /// How many rounds it was timed in.
    #[serde(default)]
    pub rounds: usize,
}

/// The jobs of `methods` in every setting of the sweeps, at the front's further K, and
/// of MPPI and MPPI+shift on the baseline ladder.
fn jobs_of(settings: &EvalSettings, methods: &[Method]) -> Vec<Job> {
    let smallest = settings.smallest_samples();
    let mut jobs = Vec::new();
    for episode in 0..settings.episodes {
        let job = |method, samples, moving| Job {
            samples,
            moving,
            episode,
            method,
            planner_samples: samples,
            seed: settings.first_seed + episode as u64,
        };
        for &method in methods {
            let settings_of_sweeps = settings
                .samples
                .iter()
                .chain(&settings.front_samples)
                .map(|&k| (k, 0))
                .chain(settings.moving_obstacles.iter().map(|&n| (smallest, n)));
            for (samples, moving) in settings_of_sweeps {
                jobs.push(job(method, samples, moving));
            }
            if matches!(method, Method::Mppi | Method::MppiShift) {
                for &samples in &settings.baseline_ladder {
                    jobs.push(job(method, samples, 0));
                }
            }
        }
    }
    jobs.sort();
    jobs.dedup();
    jobs
}

/// Runs `jobs` in parallel; `progress(done, total)` after every episode, counting from
/// `done`.
fn run_jobs<E: Env>(
    jobs: &[Job],
    make_env: &impl EnvFactory<E>,
    mppi: &MppiConfig,
    models: &Models<'_>,
    (done, total): (&AtomicUsize, usize),
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<Driven>, LearnError> {
    jobs.par_iter()
        .map(|&job| {
            crate::interrupt::check()?;
            let r = run_job(job, make_env, mppi, models);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            r
        })
        .collect()
}

/// Checks everything an evaluation needs before it starts, so that a command can do so
/// before it writes anything: the settings, the models' roles, an episode of every
/// setting (enough obstacles to move), and that each model fits the task.
pub fn check_inputs<E: Env>(
    settings: &EvalSettings,
    mppi: &MppiConfig,
    models: &Models<'_>,
    make_env: &impl EnvFactory<E>,
) -> Result<(), LearnError> {
    settings.validate()?;
    models.check_roles()?;
    check_planning_memory(settings, mppi, &make_env(settings.first_seed, 0)?)?;
    let mut moving = settings.moving_obstacles.clone();
    moving.push(0);
    for n in moving {
        let env = make_env(settings.first_seed, n)?;
        for model in [Some(models.study), models.teacher].into_iter().flatten() {
            let dim = model.card.features.dim(&env)?;
            model.check_fits(env.name(), dim, env.dynamics().control_dim(), mppi.horizon)?;
        }
    }
    Ok(())
}

/// Refuses sample counts whose planning buffers, for the episodes planning at once (one
/// per thread of the pool the evaluation runs on), need more than the machine's
/// available memory: an error naming the setting and the GiB, before any work.
fn check_planning_memory<E: Env>(
    settings: &EvalSettings,
    mppi: &MppiConfig,
    env: &E,
) -> Result<(), LearnError> {
    let largest = settings
        .samples
        .iter()
        .chain(&settings.front_samples)
        .chain(&settings.baseline_ladder)
        .copied()
        .max()
        .unwrap_or(0);
    let at_once = rayon::current_num_threads();
    let config = MppiConfig {
        samples: largest,
        ..mppi.clone()
    };
    let (m, n) = (env.dynamics().control_dim(), env.state().len());
    let Some(short) = tmppi::memory_shortfall(&config, m, n, at_once) else {
        return Ok(());
    };
    let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
    Err(LearnError::InvalidConfig {
        field: "eval.samples".into(),
        reason: match short.need {
            None => format!("K = {largest} gives planning buffers too large to count"),
            Some(need) => format!(
                "K = {largest} with H = {} needs {:.1} GiB of planning buffers for the \
                 {at_once} episodes planning at once, but the machine has {:.1} GiB \
                 available: give sample counts of at most {}",
                mppi.horizon,
                gib(need),
                gib(short.available),
                short.fits
            ),
        },
    })
}

/// Runs the evaluation of every method `models` allow; `progress(done, total)` after
/// every episode.
pub fn evaluate<E: Env>(
    settings: &EvalSettings,
    mppi: &MppiConfig,
    models: &Models<'_>,
    make_env: impl EnvFactory<E>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Evaluation, LearnError> {
    check_inputs(settings, mppi, models, &make_env)?;
    let smallest = settings.smallest_samples();
    let methods = models.methods();
    let swept: Vec<Method> = methods
        .iter()
        .copied()
        .filter(|m| !m.is_matched())
        .collect();
    let jobs = jobs_of(settings, &swept);
    let total = jobs.len() + 2 * settings.episodes;
    let done = AtomicUsize::new(0);
    progress(0, total);
    let mut results = run_jobs(&jobs, &make_env, mppi, models, (&done, total), progress)?;
    // The front: every (method, K) run without moving obstacles.
    let mut front: Vec<(Method, usize)> = jobs
        .iter()
        .filter(|j| j.moving == 0)
        .map(|j| (j.method, j.samples))
        .collect();
    front.sort();
    front.dedup();
    let (step_times, compute_match) =
        timing::time_steps(settings, &front, &make_env, mppi, models)?;
    let matched = matched_jobs(settings, &compute_match);
    results.extend(run_jobs(
        &matched,
        &make_env,
        mppi,
        models,
        (&done, total),
        progress,
    )?);

    let trajectories = trajectories_of(&swept, &results, smallest);

    let model = models.teacher.unwrap_or(models.study);
    let example = held_out_example(settings, mppi, model, &make_env)?;
    let c = &model.card.model;
    let mut episodes: Vec<EpisodeResult> = results.into_iter().map(|(r, _)| r).collect();
    episodes.sort_by_key(|r| (r.samples, r.moving_obstacles, r.episode, r.method));
    Ok(Evaluation {
        settings: settings.clone(),
        methods,
        episodes,
        trajectories,
        predicted: example.predicted,
        mppi_plan: example.mppi_plan,
        predicted_input: example.input,
        predicted_step: example.step,
        predicted_by: if models.teacher.is_some() {
            "teacher"
        } else {
            "study"
        }
        .into(),
        control_dim: c.control_dim,
        feature_dim: c.feature_dim,
        compute_match,
        step_times,
    })
}

/// The jobs of the compute-matched baselines: on every map at the smallest K without
/// moving obstacles, each planner with its matched K.
fn matched_jobs(settings: &EvalSettings, compute_match: &ComputeMatch) -> Vec<Job> {
    let smallest = settings.smallest_samples();
    (0..settings.episodes)
        .flat_map(|episode| {
            [
                (Method::MppiMatched, compute_match.mppi.samples),
                (Method::MppiShiftMatched, compute_match.shift.samples),
            ]
            .map(|(method, planner_samples)| Job {
                samples: smallest,
                moving: 0,
                episode,
                method,
                planner_samples,
                seed: settings.first_seed + episode as u64,
            })
        })
        .collect()
}

/// The path of each method of `swept` on the first map at the `smallest` K, no moving
/// obstacles.
fn trajectories_of(
    swept: &[Method],
    results: &[Driven],
    smallest: usize,
) -> Vec<(Method, Vec<[Real; 2]>)> {
    swept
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
        .collect()
}

/// One held-out example: a history of the first evaluation map, `model`'s prediction
/// for it, and MPPI's plan for it.
struct HeldOutExample {
    /// The model's input window, k × F.
    input: Vec<Real>,
    /// The model's prediction, H × m.
    predicted: Vec<Real>,
    /// MPPI's plan, H × m.
    mppi_plan: Vec<Real>,
    /// The step of the episode.
    step: usize,
}

/// MPPI (at the largest K) on the first evaluation map, recording `model`'s features:
/// the example at step 20 (or the last), and `model`'s prediction for it.
fn held_out_example<E: Env>(
    settings: &EvalSettings,
    mppi: &MppiConfig,
    model: &TrainedModel,
    make_env: &impl EnvFactory<E>,
) -> Result<HeldOutExample, LearnError> {
    let smallest = settings.smallest_samples();
    let largest = settings.samples.iter().copied().max().unwrap_or(smallest);
    let record_config = MppiConfig {
        samples: largest,
        ..mppi.clone()
    };
    let layout = model.card.features;
    let examples = collect_map(
        settings.first_seed,
        &record_config,
        None,
        layout,
        None,
        &|seed| make_env(seed, 0),
    )?
    .examples;
    let c = &model.card.model;
    let step = 20.min(examples.len().saturating_sub(1));
    let (kf, hm) = (c.history * c.feature_dim, c.horizon * c.control_dim);
    let bounds = make_env(settings.first_seed, 0)?
        .dynamics()
        .control_bounds();
    let input = examples.features[step * kf..(step + 1) * kf].to_vec();
    let predicted = LearnedWarmStart::new(model, bounds, Proposal::Replace)?
        .plan_for(&input)
        .to_vec();
    Ok(HeldOutExample {
        input,
        predicted,
        mppi_plan: examples.plans[step * hm..(step + 1) * hm].to_vec(),
        step,
    })
}
