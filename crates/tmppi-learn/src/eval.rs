//! The study's evaluation: MPPI against TransformerMPPI and the learned variants on
//! held-out maps, the same maps and noise seeds for every method, over a sweep of
//! sample counts and of moving obstacles, and MPPI given the best learned variant's
//! wall-clock per step.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tmppi::{Dynamics, Mppi, MppiConfig, PreviousOrShift, Real, Status, WarmStart};
use tmppi_envs::EnvError;
use tmppi_envs::episode::{Env, EpisodeOutcome, Observer, Policy, StepRecord, run_episode};

use crate::LearnError;
use crate::collect::collect_map;
use crate::dataset::EVALUATION_SEED_BASE;
use crate::stats::{MeanCi, Paired, Rate};
use crate::train::{Labels, TrainedModel};
use crate::warm_start::{Proposal, TransformerMppi, TransformerWarmStart};

/// The methods compared. The learned ones use the study's model (trained on the
/// collecting MPPI's plans) or the teacher's model (trained on a strong offline
/// teacher's plans, [`crate::collect::TeacherSettings`]), and use its plan as the mean
/// ([`Proposal::Replace`]) or as a candidate ([`Proposal::Candidate`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Method {
    /// MPPI warm-started from its previous plan (the study's baseline).
    #[serde(rename = "MPPI")]
    Mppi,
    /// The study's TransformerMPPI: the study's model proposes the mean, one MPPI
    /// iteration refines it.
    #[serde(rename = "TransformerMPPI")]
    TransformerMppi,
    /// MPPI with its previous plan shifted as a candidate (no model): what the candidate
    /// mechanism buys on its own.
    #[serde(rename = "MPPI+shift")]
    MppiShift,
    /// The study's model, its plan a candidate.
    #[serde(rename = "TransformerMPPI+candidate")]
    TransformerCandidate,
    /// The teacher's model, its plan the mean.
    #[serde(rename = "Teacher-TMPPI")]
    Teacher,
    /// The teacher's model, its plan a candidate.
    #[serde(rename = "Teacher-TMPPI+candidate")]
    TeacherCandidate,
    /// MPPI with as many samples as fit in the best learned variant's time per step.
    #[serde(rename = "MPPI-compute-matched")]
    MppiMatched,
}

impl Method {
    /// Every method, in table order.
    pub const ALL: [Method; 7] = [
        Method::Mppi,
        Method::TransformerMppi,
        Method::MppiShift,
        Method::TransformerCandidate,
        Method::Teacher,
        Method::TeacherCandidate,
        Method::MppiMatched,
    ];

    /// The name in tables and files.
    pub fn name(self) -> &'static str {
        match self {
            Method::Mppi => "MPPI",
            Method::TransformerMppi => "TransformerMPPI",
            Method::MppiShift => "MPPI+shift",
            Method::TransformerCandidate => "TransformerMPPI+candidate",
            Method::Teacher => "Teacher-TMPPI",
            Method::TeacherCandidate => "Teacher-TMPPI+candidate",
            Method::MppiMatched => "MPPI-compute-matched",
        }
    }

    /// The model it uses and how, if any.
    pub fn learned(self) -> Option<(Labels, Proposal)> {
        match self {
            Method::TransformerMppi => Some((Labels::Study, Proposal::Replace)),
            Method::TransformerCandidate => Some((Labels::Study, Proposal::Candidate)),
            Method::Teacher => Some((Labels::Teacher, Proposal::Replace)),
            Method::TeacherCandidate => Some((Labels::Teacher, Proposal::Candidate)),
            Method::Mppi | Method::MppiShift | Method::MppiMatched => None,
        }
    }
}

/// The models an evaluation compares: the study's, and optionally the teacher's.
pub struct Models<'a> {
    /// The study's model.
    pub study: &'a TrainedModel,
    /// The teacher's model (its methods are left out without it).
    pub teacher: Option<&'a TrainedModel>,
}

impl Models<'_> {
    fn get(&self, role: Labels) -> Option<&TrainedModel> {
        match role {
            Labels::Study => Some(self.study),
            Labels::Teacher => self.teacher,
        }
    }

    /// Checks that each model was trained on the labels of its role (the study's model
    /// on the study's, the teacher's on the teacher's): swapped or misplaced models are
    /// an error naming the folder.
    pub fn check_roles(&self) -> Result<(), LearnError> {
        for (role, model) in [
            (Labels::Study, Some(self.study)),
            (Labels::Teacher, self.teacher),
        ] {
            let Some(model) = model else { continue };
            if model.card.labels != role {
                return Err(LearnError::InvalidConfig {
                    field: match role {
                        Labels::Study => "model".into(),
                        Labels::Teacher => "teacher_model".into(),
                    },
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

/// Sums inference time, counts rejected proposals and the seeds of the sampling, and
/// records positions per step.
struct Timer {
    method: Method,
    inference: Duration,
    rejected: usize,
    /// Steps seeded by the previous plan, the shifted plan, the learned plan.
    seeded: [usize; 3],
    path: Vec<[Real; 2]>,
}

impl<E: Env, P: Policy<E> + InferenceTime> Observer<E, P> for Timer {
    fn on_start(&mut self, env: &E) {
        self.path.push([env.state()[0], env.state()[1]]);
    }
    fn on_plan(&mut self, _index: usize, _env: &E, policy: &P) {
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
    /// K the planner runs with.
    planner_samples: usize,
}

/// Builds the env of a map: `(seed, moving obstacles)`.
pub trait EnvFactory<E>: Fn(u64, usize) -> Result<E, EnvError> + Sync {}
impl<E, F: Fn(u64, usize) -> Result<E, EnvError> + Sync> EnvFactory<E> for F {}

/// An episode's result and the path driven.
type Driven = (EpisodeResult, Vec<[Real; 2]>);

/// Runs `policy` through an episode of `env` for `job`.
fn run_policy<E: Env, P: Policy<E> + InferenceTime>(
    job: Job,
    seed: u64,
    env: &mut E,
    mut policy: P,
) -> Result<Driven, LearnError> {
    let mut timer = Timer {
        method: job.method,
        inference: Duration::ZERO,
        rejected: 0,
        seeded: [0; 3],
        path: Vec::new(),
    };
    policy.reset(seed);
    let outcome: EpisodeOutcome = run_episode(env, &mut policy, &mut [&mut timer])?;
    let steps = outcome.steps.max(1) as f64;
    let inference_ms = timer.inference.as_secs_f64() * 1e3 / steps;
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
        rejected_proposals: timer.rejected,
        seeded_previous: timer.seeded[0],
        seeded_shifted: timer.seeded[1],
        seeded_learned: timer.seeded[2],
    };
    Ok((result, timer.path))
}

fn run_job<E: Env>(
    job: Job,
    make_env: &impl EnvFactory<E>,
    mppi: &MppiConfig,
    models: &Models<'_>,
) -> Result<Driven, LearnError> {
    let seed = EVALUATION_SEED_BASE + job.episode as u64;
    let mut env = make_env(seed, job.moving)?;
    let config = MppiConfig {
        samples: job.planner_samples,
        ..mppi.clone()
    };
    match job.method.learned() {
        Some((role, proposal)) => {
            let model = models.get(role).ok_or_else(|| LearnError::InvalidConfig {
                field: "eval".into(),
                reason: format!("{} needs the teacher's model", job.method.name()),
            })?;
            let policy = TransformerMppi::new(&env, config.clone(), model, proposal)?;
            run_policy(job, seed, &mut env, policy)
        }
        None if job.method == Method::MppiShift => {
            let policy = env
                .planner(config)?
                .with_warm_start(Box::new(PreviousOrShift::default()) as Box<dyn WarmStart>);
            run_policy(job, seed, &mut env, policy)
        }
        None => {
            let policy = env.planner(config)?;
            run_policy(job, seed, &mut env, policy)
        }
    }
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
    /// The step of that example.
    pub predicted_step: usize,
    /// Which model made the prediction: `teacher` when there is a teacher's model, else
    /// `study`.
    pub predicted_by: String,
    /// m.
    pub control_dim: usize,
    /// The compute-matched comparison: the learned method, its time per step and the K
    /// MPPI was given for the same time (measured one episode at a time).
    pub compute_match: ComputeMatch,
}

/// How MPPI's sample count for the compute-matched comparison was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ComputeMatch {
    /// The learned method whose time MPPI is given.
    pub method: Method,
    /// Its mean time per step (inference and MPPI, ms) at the smallest K.
    pub method_ms: f64,
    /// The K MPPI ran with, and its mean time per step (ms) there.
    pub samples: usize,
    /// See `samples`.
    pub mppi_ms: f64,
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
    /// Share of the steps whose sampling was centred on the learned plan.
    pub learned_share: f64,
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

    /// The methods of the sweeps: all but the compute-matched MPPI, which runs at the
    /// smallest K only.
    pub fn swept_methods(&self) -> Vec<Method> {
        self.methods
            .iter()
            .copied()
            .filter(|&m| m != Method::MppiMatched)
            .collect()
    }

    /// The methods with episodes in a setting, in table order.
    pub fn methods_in(&self, samples: usize, moving: usize) -> Vec<Method> {
        self.methods
            .iter()
            .copied()
            .filter(|&m| !self.select(m, samples, moving).is_empty())
            .collect()
    }

    /// The summary of `method` in one setting.
    pub fn summary(&self, method: Method, samples: usize, moving: usize) -> SettingSummary {
        let runs = self.select(method, samples, moving);
        let ok: Vec<&&EpisodeResult> = runs.iter().filter(|r| r.success).collect();
        let n = runs.len().max(1) as f64;
        let steps: usize = runs.iter().map(|r| r.steps).sum();
        SettingSummary {
            rate: Rate::of(ok.len(), runs.len()),
            collisions: runs.iter().filter(|r| r.collision).count(),
            cost: MeanCi::of(&ok.iter().map(|r| r.cost).collect::<Vec<_>>()),
            steps: MeanCi::of(&ok.iter().map(|r| r.steps as f64).collect::<Vec<_>>()),
            inference_ms: runs.iter().map(|r| r.inference_ms).sum::<f64>() / n,
            mppi_ms: runs.iter().map(|r| r.mppi_ms).sum::<f64>() / n,
            rejected: runs.iter().map(|r| r.rejected_proposals).sum(),
            learned_share: runs.iter().map(|r| r.seeded_learned).sum::<usize>() as f64
                / steps.max(1) as f64,
        }
    }

    /// The paired comparison `method` − `baseline` of `value` in one setting, over the
    /// episodes where both succeeded.
    pub fn paired(
        &self,
        method: Method,
        baseline: Method,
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
        Paired::of(&side(method), &side(baseline))
    }
}

/// How much of MPPI's own cost gap between two sample counts a method closes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GapClosed {
    /// Maps where the method at the small K and MPPI at both K succeeded.
    pub maps: usize,
    /// MPPI's mean cost on them at the small K.
    pub mppi_small: f64,
    /// MPPI's mean cost on them at the large K.
    pub mppi_large: f64,
    /// The method's mean cost on them at the small K.
    pub method: f64,
    /// (mppi_small − method) / (mppi_small − mppi_large): 1 is as good as MPPI at the
    /// large K.
    pub share: f64,
}

impl Evaluation {
    /// The share of MPPI's cost gap between K = `small` and K = `large` (no moving
    /// obstacles) that `method` at K = `small` closes, over the maps all three solve
    /// (None without such maps or without a gap).
    pub fn gap_closed(&self, method: Method, small: usize, large: usize) -> Option<GapClosed> {
        let cost = |m, k| -> Vec<Option<f64>> {
            let mut by_map = vec![None; self.settings.episodes];
            for r in self.select(m, k, 0) {
                if r.success && r.episode < by_map.len() {
                    by_map[r.episode] = Some(r.cost);
                }
            }
            by_map
        };
        let (a, b, c) = (
            cost(Method::Mppi, small),
            cost(Method::Mppi, large),
            cost(method, small),
        );
        let both: Vec<(f64, f64, f64)> = (0..a.len())
            .filter_map(|i| Some((a[i]?, b[i]?, c[i]?)))
            .collect();
        let n = both.len() as f64;
        let mean = |f: fn(&(f64, f64, f64)) -> f64| both.iter().map(f).sum::<f64>() / n;
        let (small_cost, large_cost, method_cost) = (mean(|x| x.0), mean(|x| x.1), mean(|x| x.2));
        (!both.is_empty() && small_cost > large_cost).then(|| GapClosed {
            maps: both.len(),
            mppi_small: small_cost,
            mppi_large: large_cost,
            method: method_cost,
            share: (small_cost - method_cost) / (small_cost - large_cost),
        })
    }
}

/// The jobs of `methods` in every setting of the sweeps.
fn jobs_of(settings: &EvalSettings, methods: &[Method]) -> Vec<Job> {
    let smallest = settings.smallest_samples();
    let mut jobs = Vec::new();
    for episode in 0..settings.episodes {
        for &method in methods {
            let settings_of_sweeps = settings
                .samples
                .iter()
                .map(|&k| (k, 0))
                .chain(settings.moving_obstacles.iter().map(|&n| (smallest, n)));
            for (samples, moving) in settings_of_sweeps {
                jobs.push(Job {
                    samples,
                    moving,
                    episode,
                    method,
                    planner_samples: samples,
                });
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
            let r = run_job(job, make_env, mppi, models);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            r
        })
        .collect()
}

/// The compute-matched K: the best learned method and MPPI timed one episode at a time
/// on one thread (no contention; the fastest of [`TIMING_REPEATS`] episodes) on the first map at the
/// smallest K, then MPPI on the first map at K growing by a quarter until two rungs in
/// a row take longer per step than the learned method; the largest K that did not.
fn compute_match<E: Env>(
    settings: &EvalSettings,
    make_env: &impl EnvFactory<E>,
    mppi: &MppiConfig,
    models: &Models<'_>,
) -> Result<ComputeMatch, LearnError> {
    let smallest = settings.smallest_samples();
    let method = models.best();
    let time = |method, planner_samples| -> Result<f64, LearnError> {
        let job = Job {
            samples: smallest,
            moving: 0,
            episode: 0,
            method,
            planner_samples,
        };
        // The fastest of a few episodes: the time undisturbed by the machine's noise.
        let mut best = f64::INFINITY;
        for _ in 0..TIMING_REPEATS {
            let (r, _) = run_job(job, make_env, mppi, models)?;
            best = best.min(r.inference_ms + r.mppi_ms);
        }
        Ok(best)
    };
    let method_ms = time(method, smallest)?;
    let (mut samples, mut mppi_ms) = (smallest, time(Method::Mppi, smallest)?);
    // Up the ladder while MPPI's step fits into the method's; one slower rung is taken
    // for noise unless the next is slower too.
    let mut next = smallest;
    let mut slower = 0;
    while next < MAX_MATCHED_SAMPLES && slower < 2 {
        next += next.div_ceil(4);
        let ms = time(Method::Mppi, next)?;
        if ms > method_ms {
            slower += 1;
        } else {
            (samples, mppi_ms, slower) = (next, ms, 0);
        }
    }
    Ok(ComputeMatch {
        method,
        method_ms,
        samples,
        mppi_ms,
    })
}

/// Episodes each compute-matching time is the fastest of.
const TIMING_REPEATS: usize = 3;

/// The most samples the compute-matched MPPI is given.
const MAX_MATCHED_SAMPLES: usize = 1 << 17;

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
    let mut moving = settings.moving_obstacles.clone();
    moving.push(0);
    for n in moving {
        let env = make_env(EVALUATION_SEED_BASE, n)?;
        for model in [Some(models.study), models.teacher].into_iter().flatten() {
            let dim = model.card.features.dim(&env)?;
            model.check_fits(env.name(), dim, env.dynamics().control_dim(), mppi.horizon)?;
        }
    }
    Ok(())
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
        .filter(|&m| m != Method::MppiMatched)
        .collect();
    let jobs = jobs_of(settings, &swept);
    let total = jobs.len() + settings.episodes;
    let done = AtomicUsize::new(0);
    progress(0, total);
    let mut results = run_jobs(&jobs, &make_env, mppi, models, (&done, total), progress)?;
    // Timed on one thread, as the evaluation's episodes run (each on one worker): on a
    // pool of several, a small K's step would mostly time the workers' wake-ups.
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| LearnError::InvalidConfig {
            field: "threads".into(),
            reason: format!("cannot build a one-thread pool to time the compute match: {e}"),
        })?;
    let compute_match = one_thread.install(|| compute_match(settings, &make_env, mppi, models))?;
    let matched: Vec<Job> = (0..settings.episodes)
        .map(|episode| Job {
            samples: smallest,
            moving: 0,
            episode,
            method: Method::MppiMatched,
            planner_samples: compute_match.samples,
        })
        .collect();
    results.extend(run_jobs(
        &matched,
        &make_env,
        mppi,
        models,
        (&done, total),
        progress,
    )?);

    let trajectories = swept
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
    let model = models.teacher.unwrap_or(models.study);
    let layout = model.card.features;
    let examples = collect_map(
        EVALUATION_SEED_BASE,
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
    let bounds = make_env(EVALUATION_SEED_BASE, 0)?
        .dynamics()
        .control_bounds();
    let predicted = TransformerWarmStart::new(model, bounds, Proposal::Replace)?
        .plan_for(&examples.features[step * kf..(step + 1) * kf])
        .to_vec();
    let mut episodes: Vec<EpisodeResult> = results.into_iter().map(|(r, _)| r).collect();
    episodes.sort_by_key(|r| (r.samples, r.moving_obstacles, r.episode, r.method));
    Ok(Evaluation {
        settings: settings.clone(),
        methods,
        episodes,
        trajectories,
        predicted,
        mppi_plan: examples.plans[step * hm..(step + 1) * hm].to_vec(),
        predicted_step: step,
        predicted_by: if models.teacher.is_some() {
            "teacher"
        } else {
            "study"
        }
        .into(),
        control_dim: c.control_dim,
        compute_match,
    })
}
