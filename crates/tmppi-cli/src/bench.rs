//! `tmppi bench`: planning time per control step on fixed seeded maps, and the
//! transformer's batch-1 inference time.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;

use tmppi::{Controller, Dynamics, Mppi, MppiConfig, PhaseTimes, Real, VectorUnit};
use tmppi_envs::episode::{Env, Policy, Termination};
use tmppi_envs::nav2d::{self, NavConfig, NavCost, NavEnv};
use tmppi_envs::obstacles::ReachableDiscs;
use tmppi_envs::racing::{self, Circuit, RacingConfig, RacingCost, RacingEnv};
use tmppi_envs::registry::TaskKind;
use tmppi_envs::task::{TaskOptions, TaskVisitor};
use tmppi_learn::HISTORY;
use tmppi_learn::dataset::EVALUATION_SEED_BASE;
use tmppi_learn::infer::benchmark;
use tmppi_learn::model::TransformerConfig;
use tmppi_learn::profile::Profile;

use crate::Task;

use crate::collect::print_stdout;
use crate::files::{write_atomic, write_json};
use tmppi_learn::files::{FolderKind, claim_folder};

/// Samples in the exported planning step.
const EXPORT_SAMPLES: usize = 256;
/// The last closed-loop step that may be exported.
const EXPORT_STEPS: usize = 60;

/// What `tmppi bench` times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchSelection {
    /// Every registered task, and the transformers.
    All,
    /// One task.
    One(Task),
    /// The problem a new user writes first ([`tmppi::demo`], written once against
    /// [`tmppi::Num`]).
    User,
}

/// `all`, `user` or one task's name.
pub fn parse_bench_task(text: &str) -> Result<BenchSelection, String> {
    match text {
        "all" => Ok(BenchSelection::All),
        "user" => Ok(BenchSelection::User),
        name => crate::parse_task(name).map(BenchSelection::One),
    }
}

/// K at which the user problem is timed.
const USER_SAMPLES: [usize; 4] = [100, 500, 1000, 10_000];

/// Times the user problem ([`tmppi::demo`]) in closed loop at each thread count, as
/// the tasks are timed ([`interleaved`]).
fn time_user(
    samples: usize,
    threads: &[usize],
    steps: usize,
    unit: VectorUnit,
) -> Result<Vec<Row>> {
    use tmppi::demo::{RingDiscs, START, Unicycle};
    let mut runs = Vec::new();
    for &t in threads {
        let config = MppiConfig {
            samples,
            threads: Some(t),
            vector_unit: unit,
            ..MppiConfig::default()
        };
        let mut mppi = Mppi::new(config, Unicycle, RingDiscs::default())?;
        mppi.reset(0);
        runs.push((mppi, START));
    }
    let times = interleaved(steps, &mut runs, |(mppi, x)| {
        let u = mppi.command(x)?.to_vec();
        let mut next: [Real; 3] = [0.0; 3];
        Unicycle.step(x, &u, 0, &mut next);
        // Back to the start near the goal, so every step plans a real approach.
        *x = if (next[0] - 9.0).hypot(next[1] - 9.0) < 0.5 {
            START
        } else {
            next
        };
        Ok(StepSample::of(mppi))
    })?;
    Ok(rows(
        "user",
        samples,
        threads,
        runs.iter().map(|(m, _)| m),
        times,
    ))
}

/// Options of `tmppi bench`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// `all` (every registered task, the user problem, and the transformers of the
    /// built-in profiles), `user` (a unicycle among 15 discs written as a new user writes
    /// it, once against `tmppi::Num`) or one registered task. Each task is
    /// timed at the quick profile's evaluated K (a task the profile leaves out at its own
    /// default K).
    #[arg(long, default_value = "all", value_parser = parse_bench_task)]
    pub task: BenchSelection,
    /// Thread counts to time (default: 1 and 2).
    #[arg(long, value_delimiter = ',', value_parser = crate::parse_threads)]
    pub threads: Option<Vec<usize>>,
    /// Sample counts to time each task at, comma-separated (default: the quick profile's
    /// evaluated K).
    #[arg(long, value_delimiter = ',', value_parser = crate::parse_positive)]
    pub samples: Option<Vec<usize>>,
    /// Timed back-to-back planning steps per setting, at least 1. The settings of a task
    /// and K take turns, 10 steps each (after one untimed turn): the first step of a
    /// turn is timed apart ("after a pause").
    #[arg(long, default_value_t = 60, value_parser = crate::parse_positive)]
    pub steps: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write one planning step of each task (problem, fixed samples, our costs and
    /// plan) to this folder, for the peers' same-computation check (bench/peers).
    #[arg(long)]
    pub export: Option<PathBuf>,
    /// The widest vector unit the planners may use: `avx512` (the default: the widest
    /// the CPU has), `avx2` or `baseline`, to time the narrower paths on one machine.
    #[arg(long, default_value = "avx512")]
    pub vector_unit: VectorUnit,
}

/// One timed setting.
#[derive(serde::Serialize)]
struct Row {
    problem: &'static str,
    samples: usize,
    horizon: usize,
    threads: usize,
    /// The vector unit the rollouts ran on.
    vector_unit: &'static str,
    median_ms: f64,
    p90_ms: f64,
    ns_per_sample_step: f64,
    core_ns_per_sample_step: f64,
    /// The median over the rounds of the one-thread run's median step time over this
    /// run's in the same round (absent without a one-thread run).
    paired_speedup: Option<f64>,
    /// The median time of a step after a pause (the first of each round).
    after_pause_ms: f64,
    /// The share of the back-to-back steps' parallel sections that a helper thread took
    /// part in (absent without the planner's own pool, or with no section to share).
    helped_share: Option<f64>,
    /// The same share over the steps after a pause.
    helped_share_after_pause: Option<f64>,
    /// Where a step's time goes, in ns per sample-step (medians over the steps).
    split: Split,
}

/// The split of a planning step, ns per sample-step, each part's median over the timed
/// steps: drawing the samples (timed alone, [`Mppi::time_noise`]), rolling them out,
/// scoring them and weighing each block (the fused pass less the drawing), the blocks'
/// weights combined, their weighted sums combined (with the smoothing and the clamp),
/// and the rest (proposal, candidates, bookkeeping: the median step less the parts).
#[derive(serde::Serialize, Clone, Copy)]
struct Split {
    noise: f64,
    rollout_and_cost: f64,
    weights: f64,
    sum: f64,
    rest: f64,
}

/// One timed step: its planning time, the engine's split of it, and its parallel
/// sections with how many of them a helper took part in.
#[derive(Clone, Copy)]
struct StepSample {
    planning: Duration,
    phases: PhaseTimes,
    sections: (u32, u32),
}

/// The share of `steps`' parallel sections that a helper took part in (`None` without
/// any).
fn helped_share(steps: &[StepSample]) -> Option<f64> {
    let (all, helped) = steps.iter().fold((0u64, 0u64), |(a, h), s| {
        (a + u64::from(s.sections.0), h + u64::from(s.sections.1))
    });
    (all > 0).then(|| helped as f64 / all as f64)
}

impl StepSample {
    /// The step of `mppi` that just planned.
    fn of<D: Dynamics, C: tmppi::Cost, W: tmppi::WarmStart>(mppi: &Mppi<D, C, W>) -> Self {
        let s = mppi.solution();
        Self {
            planning: s.planning_time,
            phases: s.phases,
            sections: (s.pool_sections, s.helped_sections),
        }
    }
}

/// `steps` timings of drawing the last step's samples alone ([`Mppi::time_noise`]), after
/// the timed steps (between them, they would lengthen the pauses in which a pool's
/// workers fall asleep).
fn noise_times<D: Dynamics, C: tmppi::Cost, W: tmppi::WarmStart>(
    mppi: &Mppi<D, C, W>,
    steps: usize,
) -> Vec<Duration> {
    (0..steps).map(|_| mppi.time_noise()).collect()
}

impl Row {
    /// The row of `problem` from its step times; `one_thread`: the one-thread run's,
    /// round by round, for the paired speed-up.
    fn new(
        problem: &'static str,
        timing: &Timing,
        samples: usize,
        threads: usize,
        one_thread: Option<&Timing>,
    ) -> Self {
        let ms = |f: &dyn Fn(&StepSample) -> Duration| sorted_ms(timing.steps.iter().map(f));
        let times = ms(&|s| s.planning);
        let (median, p90) = (quantile(&times, 0.5), quantile(&times, 0.9));
        let to_ns = 1e6 / (samples * timing.horizon) as f64;
        let per = median * to_ns;
        let part =
            |f: &dyn Fn(&StepSample) -> Duration| median_ms(timing.steps.iter().map(f)) * to_ns;
        let noise = median_ms(timing.noise.iter().copied()) * to_ns;
        let rolled = part(&|s| s.phases.roll_out);
        let (weights, sum) = (part(&|s| s.phases.weights), part(&|s| s.phases.sum));
        let split = Split {
            noise,
            rollout_and_cost: rolled - noise,
            weights,
            sum,
            rest: per - rolled - weights - sum,
        };
        Self {
            problem,
            samples,
            horizon: timing.horizon,
            threads,
            vector_unit: timing.vector_unit.name(),
            median_ms: median,
            p90_ms: p90,
            ns_per_sample_step: per,
            core_ns_per_sample_step: per * threads as f64,
            paired_speedup: one_thread.map(|one| paired_speedup(one, timing)),
            after_pause_ms: median_ms(timing.after_pause.iter().map(|s| s.planning)),
            helped_share: helped_share(&timing.steps),
            helped_share_after_pause: helped_share(&timing.after_pause),
            split,
        }
    }
}

/// A share as a whole percentage, or a dash.
fn percent(share: Option<f64>) -> String {
    share.map_or_else(|| "–".to_string(), |x| format!("{:.0}%", x * 100.0))
}

/// The median over the rounds of `one`'s median step time over `other`'s in the same
/// round.
fn paired_speedup(one: &Timing, other: &Timing) -> f64 {
    let round_medians = |t: &Timing| -> Vec<f64> {
        let rounds = t.steps.chunks(ROUND - 1);
        rounds
            .map(|r| median_ms(r.iter().map(|s| s.planning)))
            .collect()
    };
    let pairs = round_medians(one).into_iter().zip(round_medians(other));
    quantile(&sorted(pairs.map(|(a, b)| a / b).collect()), 0.5)
}

/// `values`, sorted.
fn sorted(mut values: Vec<f64>) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    values
}

/// Durations in ms, sorted.
fn sorted_ms(durations: impl Iterator<Item = Duration>) -> Vec<f64> {
    sorted(durations.map(|d| d.as_secs_f64() * 1e3).collect())
}

/// The median of durations, in ms.
fn median_ms(durations: impl Iterator<Item = Duration>) -> f64 {
    quantile(&sorted_ms(durations), 0.5)
}

/// How long [`cross_cpu_round_trip_ns`] may take.
const ROUND_TRIP_DEADLINE: Duration = Duration::from_millis(200);

/// The median time of a round trip between two threads spinning on one atomic, in ns:
/// one thread's store seen by the other, and its answer seen back (batches of 100 round
/// trips, the median batch). It is the least that handing a parallel section to a
/// helper and back can cost on this machine in this minute; on a virtual machine it
/// moves with where the host runs the vCPUs, and a second thread gives the planner far
/// less where it is long (docs/performance.md, "The host's modes"). `None` with fewer
/// than 2 CPUs (the threads would take turns), if the other thread cannot be started,
/// or if fewer than a tenth of the batches were done by `deadline`.
fn cross_cpu_round_trip_ns(deadline: Duration) -> Option<f64> {
    const BATCHES: usize = 200;
    const PER_BATCH: u64 = 100;
    const STOP: u64 = u64::MAX;
    if std::thread::available_parallelism().map_or(true, |n| n.get() < 2) {
        return None;
    }
    let turn = AtomicU64::new(0);
    let deadline = Instant::now() + deadline;
    let mut batches = Vec::with_capacity(BATCHES);
    let started = std::thread::scope(|scope| {
        // The other thread answers each odd value with the next even one, and only that
        // value: a compare-exchange, so that an answer can never overwrite the stop.
        let answering = std::thread::Builder::new().spawn_scoped(scope, || {
            loop {
                match turn.load(Ordering::Acquire) {
                    STOP => return,
                    v if v % 2 == 1 => {
                        _ = turn.compare_exchange(v, v + 1, Ordering::AcqRel, Ordering::Acquire);
                    }
                    _ => std::hint::spin_loop(),
                }
            }
        });
        if answering.is_err() {
            return false;
        }
        let mut v = 0;
        'timing: while batches.len() < BATCHES && Instant::now() < deadline {
            let started = Instant::now();
            for _ in 0..PER_BATCH {
                turn.store(v + 1, Ordering::Release);
                v += 2;
                let mut spins = 0u32;
                while turn.load(Ordering::Acquire) != v {
                    std::hint::spin_loop();
                    spins = spins.wrapping_add(1);
                    if spins.is_multiple_of(4096) && Instant::now() > deadline {
                        break 'timing;
                    }
                }
            }
            batches.push(started.elapsed().as_secs_f64() * 1e9 / PER_BATCH as f64);
        }
        turn.store(STOP, Ordering::Release);
        true
    });
    (started && batches.len() >= BATCHES / 10).then(|| quantile(&sorted(batches), 0.5))
}

/// [`cross_cpu_round_trip_ns`] before and after a benchmark's timings.
#[derive(serde::Serialize, Clone, Copy)]
struct RoundTrips {
    before: Option<f64>,
    after: Option<f64>,
}

/// The timed planning steps of one setting.
struct Timing {
    /// Back-to-back steps, in rounds of [`ROUND`] − 1.
    steps: Vec<StepSample>,
    /// The first step of each round, after a pause.
    after_pause: Vec<StepSample>,
    /// The drawing of the samples alone, timed as often.
    noise: Vec<Duration>,
    horizon: usize,
    vector_unit: VectorUnit,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Closed-loop steps each run takes in a row in a round of [`interleaved`]. The first
/// follows a pause (the other runs' turns, in which a pool's idle threads may fall
/// asleep) and is timed apart; the rest are back to back, as in a control loop.
const ROUND: usize = 10;

/// Rounds in which each of `runs` takes [`ROUND`] closed-loop steps (`step`) in a row,
/// in turn, after one untimed round, until each has at least `steps` back-to-back steps:
/// each run's [`Timing`] samples. Interleaved, so that the runs see the same minutes of
/// a machine whose speed drifts and a round's steps can be compared in pairs; the order
/// alternates between rounds, so that no run always follows the same one.
fn interleaved<R>(
    steps: usize,
    runs: &mut [R],
    mut step: impl FnMut(&mut R) -> Result<StepSample>,
) -> Result<Vec<(Vec<StepSample>, Vec<StepSample>)>> {
    let rounds = steps.div_ceil(ROUND - 1);
    let mut times = vec![(Vec::new(), Vec::new()); runs.len()];
    for round in 0..=rounds {
        let order: Vec<usize> = if round % 2 == 0 {
            (0..runs.len()).collect()
        } else {
            (0..runs.len()).rev().collect()
        };
        for i in order {
            let (back_to_back, after_pause) = &mut times[i];
            for j in 0..ROUND {
                let sample = step(&mut runs[i])?;
                match (round, j) {
                    (0, _) => {}
                    (_, 0) => after_pause.push(sample),
                    _ => back_to_back.push(sample),
                }
            }
        }
    }
    Ok(times)
}

/// The rows of `problem` at K = `samples`, one per thread count of `threads`, from the
/// interleaved step times of the runs' planners (`planners`, in the same order).
fn rows<'a, D, C, W>(
    problem: &'static str,
    samples: usize,
    threads: &[usize],
    planners: impl Iterator<Item = &'a Mppi<D, C, W>>,
    times: Vec<(Vec<StepSample>, Vec<StepSample>)>,
) -> Vec<Row>
where
    D: Dynamics + 'a,
    C: tmppi::Cost + 'a,
    W: tmppi::WarmStart + 'a,
{
    let timings: Vec<Timing> = planners
        .zip(times)
        .map(|(mppi, (steps, after_pause))| Timing {
            noise: noise_times(mppi, steps.len()),
            horizon: mppi.config().horizon,
            vector_unit: mppi.vector_unit(),
            steps,
            after_pause,
        })
        .collect();
    let one_thread = threads.iter().position(|&t| t == 1).map(|i| &timings[i]);
    threads
        .iter()
        .zip(&timings)
        .map(|(&t, timing)| Row::new(problem, timing, samples, t, one_thread))
        .collect()
}

/// Plans `env` in closed loop with K = [`EXPORT_SAMPLES`] until a step where samples
/// collide, then writes that planning step to `dir`: `T.json` (the problem, our costs
/// and plan, the discs the rollouts test), `T-samples.f32` (the clamped samples V,
/// K × H × m little-endian) and, for racing, `T-lane.i8` (the lane's clearance
/// field, quantised).
/// `describe` gives the task's own fields and files.
fn export_step<E: Env>(
    mut env: E,
    describe: impl Fn(&E::Cost, &str, usize) -> (serde_json::Value, Vec<(String, Vec<u8>)>),
    dir: &Path,
) -> Result<()> {
    let config = MppiConfig {
        samples: EXPORT_SAMPLES,
        ..env.default_mppi()
    };
    let (k, h) = (config.samples, config.horizon);
    let mut mppi = env.planner(config.clone())?;
    mppi.reset(0);
    // The first step from step 4 on where at least 5% of the samples collide, so the
    // check covers the collision test too (or step 60).
    let mut state = env.state().to_vec();
    for step in 0..=EXPORT_STEPS {
        state.copy_from_slice(env.state());
        let u = mppi.act(&env)?.to_vec();
        let collisions = mppi.solution().collision_share;
        if step == EXPORT_STEPS || (step >= 4 && collisions >= 0.05) {
            break;
        }
        if env.step(&u).termination != Termination::Running {
            anyhow::bail!("the {} episode ended before the exported step", env.name());
        }
    }
    let m = mppi.bounds().dim();
    let mut samples = Vec::with_capacity(k * h * m * 4);
    let mut v = vec![0.0; h * m];
    for s in 0..k {
        mppi.sample(s, &mut v);
        samples.extend(v.iter().flat_map(|x| x.to_le_bytes()));
    }
    let name = env.name();
    let (task_fields, files) = describe(mppi.cost(), name, h);
    let bounds = mppi.bounds();
    let mut fields = serde_json::json!({
        "task": name,
        "samples": k,
        "horizon": h,
        "state_dim": state.len(),
        "control_dim": m,
        "dt": tmppi_envs::DT,
        "temperature": config.temperature,
        "noise_sigma": config.noise_sigma,
        "exploration": config.exploration,
        "bounds": bounds.lower.iter().zip(&bounds.upper).map(|(l, u)| [l, u]).collect::<Vec<_>>(),
        "state": state,
        "mean": mppi.mean(),
        "costs": mppi.costs(),
        "collided": mppi.collided(),
        "plan": mppi.solution().plan,
        "samples_file": format!("{name}-samples.f32"),
    });
    if let (Some(all), serde_json::Value::Object(extra)) = (fields.as_object_mut(), task_fields) {
        all.extend(extra);
    }
    for (file, bytes) in files {
        write_atomic(&dir.join(file), &bytes)?;
    }
    write_atomic(&dir.join(format!("{name}-samples.f32")), &samples)?;
    Ok(write_json(&dir.join(format!("{name}.json")), &fields)?)
}

/// The discs a planning cost tests exactly: their centres, the margin-inflated radius,
/// and per horizon step the reach beyond which points count as collisions. (The cost
/// tests at step t only the discs step t can reach; testing all of them at every step
/// gives the same result.)
fn describe_discs(discs: &ReachableDiscs, radius: f32, horizon: usize) -> serde_json::Value {
    serde_json::json!({
        "centres": discs.centres().collect::<Vec<_>>(),
        "radius": radius + tmppi_envs::obstacles::DISC_MARGIN,
        "origin": discs.origin(),
        "reach": (0..horizon).map(|t| discs.reach_at(t)).collect::<Vec<_>>(),
    })
}

/// The navigation cost's fields for [`export_step`].
fn describe_nav(
    cost: &NavCost,
    _name: &str,
    horizon: usize,
) -> (serde_json::Value, Vec<(String, Vec<u8>)>) {
    let fields = serde_json::json!({
        "goal": nav2d::GOAL,
        "map_half_size": nav2d::MAP_HALF_SIZE,
        "collision_penalty": tmppi_envs::COLLISION_PENALTY,
        "discs": describe_discs(cost.discs(), nav2d::OBSTACLE_RADIUS, horizon),
    });
    (fields, Vec::new())
}

/// The racing cost's fields (the horizon's references, the discs) and its lane field
/// for [`export_step`].
fn describe_racing(
    cost: &RacingCost,
    name: &str,
    horizon: usize,
) -> (serde_json::Value, Vec<(String, Vec<u8>)>) {
    let lane = cost.circuit().lane();
    // The built-in track's field: a square from −half to half.
    let [n, ny] = lane.nodes();
    debug_assert_eq!(n, ny);
    let file = format!("{name}-lane.i8");
    let fields = serde_json::json!({
        "references": cost.references(),
        "max_speed": racing::MAX_SPEED,
        "wheelbase": racing::WHEELBASE,
        "map_half_size": tmppi_envs::track::MAP_HALF_SIZE,
        "collision_penalty": tmppi_envs::COLLISION_PENALTY,
        "heading_indicator": false,
        "discs": describe_discs(cost.discs(), racing::OBSTACLE_RADIUS, horizon),
        "lane": {
            "half_size": -lane.bounds().lo[0],
            "cell": tmppi_envs::field::CELL,
            "nodes": lane.nodes(),
            "step": tmppi_envs::field::STEP,
            "margin": tmppi_envs::field::MARGIN,
            "file": file,
        },
    });
    let bytes = (0..n * n)
        .map(|k| lane.quantised(k % n, k / n) as u8)
        .collect();
    (fields, vec![(file, bytes)])
}

/// Times one registered task's planning step at `samples` (its default K without them)
/// on each thread count, on the first evaluation map.
struct TimeTask<'a> {
    samples: Option<&'a [usize]>,
    threads: &'a [usize],
    steps: usize,
    vector_unit: VectorUnit,
}

impl TaskVisitor for TimeTask<'_> {
    type Output = Result<Vec<Row>>;

    fn visit<T: tmppi_envs::task::Task>(self, task: T) -> Result<Vec<Row>> {
        let make = || -> Result<T::Env> { Ok(task.episode(EVALUATION_SEED_BASE, 0)?) };
        let samples = match self.samples {
            Some(k) => k.to_vec(),
            None => vec![make()?.default_mppi().samples],
        };
        let mut out = Vec::new();
        for &k in &samples {
            let mut runs = Vec::new();
            for &t in self.threads {
                let env = make()?;
                let config = MppiConfig {
                    samples: k,
                    threads: Some(t),
                    vector_unit: self.vector_unit,
                    ..env.default_mppi()
                };
                let mut mppi = env.planner(config)?;
                mppi.reset(0);
                runs.push((env, mppi));
            }
            let times = interleaved(self.steps, &mut runs, |(env, mppi)| {
                let u = mppi.act(env)?.to_vec();
                if env.step(&u).termination != Termination::Running {
                    *env = make()?;
                }
                Ok(StepSample::of(mppi))
            })?;
            let planners = runs.iter().map(|(_, m)| m);
            out.extend(rows(task.name(), k, self.threads, planners, times));
        }
        Ok(out)
    }
}

/// The transformers a profile trains for a task (the study's, and the teacher's if it
/// has one), sized for the task's features, horizon and controls.
struct ProfileModels<'a> {
    profile: &'a Profile,
}

impl TaskVisitor for ProfileModels<'_> {
    type Output = Result<Vec<(String, TransformerConfig)>>;

    fn visit<T: tmppi_envs::task::Task>(self, task: T) -> Self::Output {
        let Ok(settings) = self.profile.task(task.name()) else {
            return Ok(Vec::new());
        };
        let env = task.episode(EVALUATION_SEED_BASE, 0)?;
        let (horizon, m) = (env.default_mppi().horizon, env.dynamics().control_dim());
        let name = |what: &str| format!("{} {} {what}", self.profile.name, task.name());
        let mut models = vec![(
            name("study"),
            settings.train.model(env.feature_dim(), HISTORY, horizon, m),
        )];
        if let Some(t) = &settings.teacher {
            let f = t.collect.features.dim(&env)?;
            models.push((name("teacher"), t.train.model(f, HISTORY, horizon, m)));
        }
        Ok(models)
    }
}

/// The timings as Markdown tables: the planning steps, the round trips, where a
/// one-thread step goes, and the transformers' inference.
fn render_tables(
    rows: &[Row],
    round_trips: Option<RoundTrips>,
    inference: &[serde_json::Value],
) -> String {
    let mut out = String::from(
        "| problem | K | H | threads | vector unit | median ms | p90 ms | ns per sample-step | per-core ns | × 1 thread, paired | helped | after a pause ms | helped after a pause |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.1} | {:.1} | {} | {} | {:.3} | {} |",
            r.problem,
            r.samples,
            r.horizon,
            r.threads,
            r.vector_unit,
            r.median_ms,
            r.p90_ms,
            r.ns_per_sample_step,
            r.core_ns_per_sample_step,
            r.paired_speedup
                .map_or_else(|| "–".to_string(), |x| format!("{x:.2}")),
            percent(r.helped_share),
            r.after_pause_ms,
            percent(r.helped_share_after_pause),
        );
    }
    if let Some(RoundTrips { before, after }) = round_trips {
        let ns = |x: Option<f64>| x.map_or_else(|| "–".to_string(), |x| format!("{x:.0} ns"));
        let _ = writeln!(
            out,
            "\nA round trip between two threads spinning on one atomic (the least a hand-off \
             to a helper and back costs): {} before these timings, {} after; on a virtual \
             machine it moves with where the host runs its CPUs, and two threads help less \
             where it is long.",
            ns(before),
            ns(after)
        );
    }
    out.push_str(
        "\nWhere a one-thread step goes, ns per sample-step (medians; the noise timed alone, \
         the rollout and cost = the fused pass less it, each block weighed and summed in \
         it too; weights and sum = the blocks' shares combined; the rest = proposal, \
         candidates, bookkeeping):\n\n| problem | K | noise | rollout + cost | weights | sum | rest |\n|---|---|---|---|---|---|---|\n",
    );
    for r in rows.iter().filter(|r| r.threads == 1) {
        let s = &r.split;
        let _ = writeln!(
            out,
            "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
            r.problem, r.samples, s.noise, s.rollout_and_cost, s.weights, s.sum, s.rest
        );
    }
    if !inference.is_empty() {
        out.push_str("\n| transformer (batch 1, H steps) | median ms |\n|---|---|\n");
        for i in inference {
            let _ = writeln!(
                out,
                "| {} | {:.3} |",
                i["model"].as_str().unwrap_or(""),
                i["median_ms"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    out
}

/// `tmppi bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    let threads = args.threads.clone().unwrap_or_else(|| vec![1, 2]);
    let tasks: Vec<Task> = match args.task {
        BenchSelection::One(t) => vec![t],
        BenchSelection::All => TaskKind::ALL.to_vec(),
        BenchSelection::User => Vec::new(),
    };
    if let Some(dir) = &args.export {
        let _claim = claim_folder(dir, FolderKind::BenchExport)?;
        // The peers implement the study's two tasks.
        let seed = EVALUATION_SEED_BASE;
        if tasks.contains(&TaskKind::Nav2d) {
            export_step(NavEnv::new(NavConfig::default(), seed)?, describe_nav, dir)?;
        }
        if tasks.contains(&TaskKind::Racing) {
            let env = RacingEnv::new(RacingConfig::default(), Circuit::builtin(), seed)?;
            export_step(env, describe_racing, dir)?;
        }
    }
    let quick = Profile::resolve("quick")?;
    let several = threads.iter().any(|&t| t > 1);
    let round_trip_before = several
        .then(|| cross_cpu_round_trip_ns(ROUND_TRIP_DEADLINE))
        .flatten();
    let mut rows = Vec::new();
    for &task in &tasks {
        let visitor = TimeTask {
            samples: args.samples.as_deref().or_else(|| {
                quick
                    .task(task.name())
                    .ok()
                    .map(|p| p.eval.samples.as_slice())
            }),
            threads: &threads,
            steps: args.steps,
            vector_unit: args.vector_unit,
        };
        rows.extend(task.visit(&TaskOptions::default(), visitor)??);
    }
    if matches!(args.task, BenchSelection::User | BenchSelection::All) {
        for k in USER_SAMPLES {
            rows.extend(time_user(k, &threads, args.steps, args.vector_unit)?);
        }
    }

    // The transformers, batch 1, the hand-written path (single-threaded by design).
    let mut inference = Vec::new();
    if args.task == BenchSelection::All {
        for profile in [quick, Profile::resolve("paper")?] {
            for &task in &tasks {
                let visitor = ProfileModels { profile: &profile };
                for (name, config) in task.visit(&TaskOptions::default(), visitor)?? {
                    let median_ms = benchmark(&config, 50)?;
                    inference.push(serde_json::json!({ "model": name, "median_ms": median_ms }));
                }
            }
        }
    }

    let round_trips = several.then(|| RoundTrips {
        before: round_trip_before,
        after: cross_cpu_round_trip_ns(ROUND_TRIP_DEADLINE),
    });
    if args.json {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "planning": rows,
            "inference": inference,
            "cross_cpu_round_trip_ns": round_trips,
        }))?;
        return print_stdout(&(text + "\n"));
    }
    print_stdout(&render_tables(&rows, round_trips, &inference))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_round_trip_ends_by_its_deadline_and_is_a_time_where_timed() {
        // With no time at all nothing is timed, and it returns: the answering thread
        // stops (else the scope would never end).
        assert_eq!(cross_cpu_round_trip_ns(Duration::ZERO), None);
        // With time to spare on two CPUs, a round trip (a generous deadline: on a busy
        // machine the other thread may wait for a CPU between answers).
        let started = Instant::now();
        let ns = cross_cpu_round_trip_ns(Duration::from_secs(30));
        assert!(started.elapsed() < Duration::from_secs(40));
        if std::thread::available_parallelism().map_or(1, |n| n.get()) >= 2 {
            let ns = ns.expect("20 batches of 100 round trips in 30 s");
            assert!(ns > 0.0 && ns < 1e7, "{ns} ns a round trip");
        } else {
            assert_eq!(ns, None);
        }
    }
}
