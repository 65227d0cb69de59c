//! Data collection: MPPI on many seeded training maps, recording at every step the
//! feature history and the plan U* it produced.
//!
//! Maps run in parallel; a shard of maps is written atomically and then listed in the
//! manifest, so a killed collection resumes where it stopped and loses at most the
//! shard in progress.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tmppi::{Controller, Dynamics, Mppi, MppiConfig, Real, WarmStartKind};
use tmppi_envs::EnvError;
use tmppi_envs::episode::{Env, Observer, Policy, run_episode};

use crate::features::FeatureLayout;

use crate::dataset::{
    Dataset, Examples, FORMAT_VERSION, MANIFEST, MAX_TRAINING_MAPS, Manifest, ShardEntry,
    TRAINING_SEED_BASE, write_shard,
};
pub use crate::dataset::{DriverRecord, TeacherStats};
use crate::files::{FolderKind, claim_folder, verify_file};
use crate::history::FeatureHistory;
use crate::train::{Labels, TrainedModel};
use crate::warm_start::{LearnedMppi, Proposal};
use crate::{HISTORY, LearnError};

/// Settings of data collection for one task (every field is required in a profile).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectSettings {
    /// Number of training maps (episodes), each with its own seed.
    pub maps: usize,
    /// K, MPPI samples per planning step while collecting.
    pub samples: usize,
    /// Maps per dataset shard: a killed collection loses at most one shard.
    pub maps_per_shard: usize,
    /// A stronger planner that labels the states the collection's MPPI visits (absent:
    /// the labels are the collecting MPPI's own plans, as in the study).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<TeacherSettings>,
    /// The feature layout recorded (the study's by default).
    #[serde(default, skip_serializing_if = "FeatureLayout::is_absolute")]
    pub features: FeatureLayout,
}

/// The offline teacher: MPPI with many more samples and several iterations per state,
/// warm-started from its own shifted plan, planning from every state the collecting
/// MPPI visits. Its plan is the example's label; the driver's own plan is not used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeacherSettings {
    /// K of the teacher.
    pub samples: usize,
    /// MPPI iterations per state.
    pub iterations: usize,
    /// λ of the teacher's weights.
    pub temperature: Real,
    /// Every this many maps (the first included), a second teacher with other noise
    /// labels the same states, to measure how repeatable the labels are.
    pub repeat_every: usize,
}

impl TeacherSettings {
    /// The teacher's MPPI settings on top of the task's `mppi`.
    pub fn mppi(&self, mppi: &MppiConfig) -> MppiConfig {
        MppiConfig {
            samples: self.samples,
            iterations: self.iterations,
            temperature: self.temperature,
            warm_start: WarmStartKind::Shift,
            ..mppi.clone()
        }
    }
}

impl Default for CollectSettings {
    fn default() -> Self {
        Self {
            maps: 40,
            samples: 300,
            maps_per_shard: 4,
            teacher: None,
            features: FeatureLayout::Absolute,
        }
    }
}

impl CollectSettings {
    /// Checks the fields.
    pub fn validate(&self) -> Result<(), LearnError> {
        let bad = |field: &str, reason: &str| {
            Err(LearnError::InvalidConfig {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if self.maps == 0 {
            return bad("collect.maps", "must be at least 1");
        }
        if self.samples == 0 {
            return bad("collect.samples", "must be at least 1");
        }
        if self.maps_per_shard == 0 {
            return bad("collect.maps_per_shard", "must be at least 1");
        }
        if let Some(t) = &self.teacher {
            if t.samples == 0 {
                return bad("collect.teacher.samples", "must be at least 1");
            }
            if t.iterations == 0 {
                return bad("collect.teacher.iterations", "must be at least 1");
            }
            if !(t.temperature.is_finite() && t.temperature > 0.0) {
                return bad("collect.teacher.temperature", "must be finite and > 0");
            }
            if t.repeat_every == 0 {
                return bad("collect.teacher.repeat_every", "must be at least 1");
            }
        }
        Ok(())
    }
}

/// What to collect.
#[derive(Debug, Clone)]
pub struct CollectRequest {
    /// `nav2d` or `racing`.
    pub task: String,
    /// The profile's name (recorded in the manifest).
    pub profile: String,
    /// Maps, samples, shard size.
    pub settings: CollectSettings,
    /// MPPI settings (the task's defaults) but for K, which is `settings.samples`: the
    /// one place it is set.
    pub mppi: MppiConfig,
    /// The task's settings, recorded in the manifest.
    pub task_config: serde_json::Value,
    /// Stop after this many new shards (to test resuming; `None` runs to the end).
    pub stop_after_shards: Option<usize>,
    /// The learned controller that drives the episodes instead of the collecting MPPI
    /// (a DAgger round; needs a teacher to label the states it visits).
    pub driver: Option<Driver>,
    /// The first map: the maps are `TRAINING_SEED_BASE + first_map + i` (a DAgger round
    /// drives on maps no earlier round used).
    pub first_map: usize,
}

/// The learned controller of a DAgger round: the model's plan a candidate beside MPPI's
/// own ([`Proposal::Candidate`]), planning with `samples`.
#[derive(Debug, Clone)]
pub struct Driver {
    /// The model.
    pub model: TrainedModel,
    /// K it plans with.
    pub samples: usize,
}

/// Where a collection stands, for progress displays.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CollectProgress {
    /// Maps finished, the resumed ones included.
    pub maps_done: usize,
    /// Maps in all.
    pub maps_total: usize,
    /// Examples recorded so far.
    pub examples: usize,
    /// Something to tell the user, e.g. that a damaged shard is collected again.
    pub notice: Option<String>,
}

/// The teacher planners of one map: the labeller, and the second one that labels the
/// same states again with other noise (on the maps that measure repeatability).
struct Teacher<E: Env> {
    labeller: Mppi<E::Dynamics, E::Cost>,
    second: Option<Mppi<E::Dynamics, E::Cost>>,
    stats: TeacherStats,
    failure: Option<tmppi::StateError>,
}

impl<E: Env> Teacher<E> {
    fn new(env: &E, config: &MppiConfig, seed: u64, repeat: bool) -> Result<Self, LearnError> {
        let planner = |salt: u64| -> Result<Mppi<E::Dynamics, E::Cost>, LearnError> {
            let mut p = env.planner(config.clone())?;
            p.reset(seed ^ salt);
            Ok(p)
        };
        Ok(Self {
            labeller: planner(0x7eac_4e55_0000_0001)?,
            second: repeat.then(|| planner(0x7eac_4e55_0000_0002)).transpose()?,
            stats: TeacherStats::default(),
            failure: None,
        })
    }

    /// Plans from the env's state; the label is then `self.labeller.solution().plan`.
    fn label(&mut self, env: &E) {
        if let Err(e) = self.labeller.act(env) {
            self.failure.get_or_insert(e);
            return;
        }
        let s = self.labeller.solution();
        self.stats.labels += 1;
        self.stats.no_finite_cost += usize::from(s.status == tmppi::Status::NoFiniteCost);
        self.stats.ess_sum += s.effective_sample_size as f64;
        self.stats.seconds += s.planning_time.as_secs_f64();
        let Some(second) = &mut self.second else {
            return;
        };
        if let Err(e) = second.act(env) {
            self.failure.get_or_insert(e);
            return;
        }
        let (a, b) = (&self.labeller.solution().plan, &second.solution().plan);
        let st = &mut self.stats;
        for v in [&mut st.pair_sq_diff, &mut st.pair_sum, &mut st.pair_sq_sum] {
            v.resize(a.len(), 0.0);
        }
        st.pairs += 1;
        for (j, (&x, &y)) in a.iter().zip(b).enumerate() {
            let (x, y) = (x as f64, y as f64);
            st.pair_sq_diff[j] += (x - y) * (x - y);
            st.pair_sum[j] += x;
            st.pair_sq_sum[j] += x * x;
        }
    }
}

/// Records the feature history and the label at every step of an episode: the
/// teacher's plan if there is one, else the collecting MPPI's own.
struct Recorder<E: Env> {
    layout: FeatureLayout,
    history: FeatureHistory,
    current: Vec<Real>,
    seed: i64,
    examples: Examples,
    teacher: Option<Teacher<E>>,
}

impl<E: Env, P: Policy<E>> Observer<E, P> for Recorder<E> {
    fn on_plan(&mut self, index: usize, env: &E, policy: &P) {
        self.layout.write(env, &mut self.current);
        self.history.push(&self.current);
        self.examples
            .features
            .extend_from_slice(self.history.window());
        let label = match &mut self.teacher {
            Some(teacher) => {
                teacher.label(env);
                &teacher.labeller.solution().plan
            }
            None => &policy.solution().plan,
        };
        self.examples.plans.extend_from_slice(label);
        self.examples.map_seed.push(self.seed);
        self.examples.step.push(index as i64);
    }
    fn stop(&mut self) -> bool {
        crate::interrupt::requested()
    }
}

/// One map's collection: its examples, whether the episode succeeded, and what the
/// teacher measured (with a teacher).
pub struct MapExamples {
    /// Feature history → label, at every step.
    pub examples: Examples,
    /// Whether the collecting MPPI's episode succeeded.
    pub success: bool,
    /// The teacher's measurements.
    pub teacher: Option<TeacherStats>,
}

/// Runs MPPI (`mppi`), or the learned `driver`, on one map and records at every step
/// the feature history (in `layout`) and the label: the plan of `teacher` (MPPI
/// settings; a second teacher relabels the states when `repeat`) from the same state,
/// or without one the collecting MPPI's own plan.
pub fn collect_map<E: Env>(
    seed: u64,
    mppi: &MppiConfig,
    teacher: Option<(&MppiConfig, bool)>,
    layout: FeatureLayout,
    driver: Option<&Driver>,
    make_env: &(impl Fn(u64) -> Result<E, EnvError> + Sync),
) -> Result<MapExamples, LearnError> {
    let mut env = make_env(seed)?;
    if driver.is_some() && teacher.is_none() {
        return Err(LearnError::InvalidConfig {
            field: "collect.teacher".into(),
            reason: "a learned driver needs a teacher to label the states it visits".into(),
        });
    }
    let teacher = teacher
        .map(|(config, repeat)| Teacher::new(&env, config, seed, repeat))
        .transpose()?;
    let dim = layout.dim(&env)?;
    let mut recorder = Recorder {
        layout,
        history: FeatureHistory::new(HISTORY, dim),
        current: vec![0.0; dim],
        seed: seed as i64,
        examples: Examples::default(),
        teacher,
    };
    let outcome = match driver {
        Some(d) => {
            let config = MppiConfig {
                samples: d.samples,
                ..mppi.clone()
            };
            let mut policy = LearnedMppi::new(&env, config, &d.model, Proposal::Candidate)?;
            policy.reset(seed);
            run_episode(&mut env, &mut policy, &mut [&mut recorder])?
        }
        None => {
            let mut planner = env.planner(mppi.clone())?;
            planner.reset(seed);
            run_episode(&mut env, &mut planner, &mut [&mut recorder])?
        }
    };
    // Stopped on request ([`Recorder`] asks after every step): not a map's examples.
    crate::interrupt::check()?;
    let teacher = match recorder.teacher {
        Some(Teacher {
            failure: Some(e), ..
        }) => return Err(e.into()),
        Some(t) => Some(t.stats),
        None => None,
    };
    Ok(MapExamples {
        examples: recorder.examples,
        success: outcome.success(),
        teacher,
    })
}

/// The manifest a request asks for, before any shard exists.
fn requested_manifest<E: Env>(request: &CollectRequest, probe: &E) -> Result<Manifest, LearnError> {
    Ok(Manifest {
        format_version: FORMAT_VERSION,
        task: request.task.clone(),
        profile: request.profile.clone(),
        feature_dim: request.settings.features.dim(probe)?,
        features: request.settings.features,
        history: HISTORY,
        horizon: request.mppi.horizon,
        control_dim: probe.dynamics().control_dim(),
        mppi: MppiConfig {
            samples: request.settings.samples,
            ..request.mppi.clone()
        },
        teacher: request
            .settings
            .teacher
            .as_ref()
            .map(|t| t.mppi(&request.mppi)),
        teacher_repeat_every: request.settings.teacher.as_ref().map(|t| t.repeat_every),
        task_config: request.task_config.clone(),
        map_seeds: (0..request.settings.maps as u64)
            .map(|i| TRAINING_SEED_BASE + request.first_map as u64 + i)
            .collect(),
        driver: request.driver.as_ref().map(|d| DriverRecord {
            model: d.model.dir.display().to_string(),
            config_sha256: d.model.config_sha256.clone(),
            samples: d.samples,
        }),
        maps_per_shard: request.settings.maps_per_shard,
        shards: Vec::new(),
        normalisers_sha256: None,
        complete: false,
    })
}

/// Takes the listed shards whose file is missing or fails its checksum off the manifest
/// (and saves it), so that they are collected again; says which through `progress`.
fn drop_damaged_shards(
    manifest: &mut Manifest,
    out: &Path,
    progress: &(dyn Fn(CollectProgress) + Sync),
) -> Result<(), LearnError> {
    // Missing or failing its checksum means collect it again; any other error (a
    // permission, an I/O fault) stops here, so a readable shard is never overwritten.
    let mut damaged = Vec::new();
    let mut other = None;
    manifest.shards.retain(
        |entry| match verify_file(&out.join(&entry.file), &entry.sha256) {
            Ok(_) => true,
            Err(e @ LearnError::Corrupt { .. }) => {
                damaged.push(e.to_string());
                false
            }
            Err(LearnError::Io { error, .. }) if error.kind() == std::io::ErrorKind::NotFound => {
                damaged.push(format!("{}: missing", out.join(&entry.file).display()));
                false
            }
            Err(e) => {
                other.get_or_insert(e);
                true
            }
        },
    );
    if let Some(e) = other {
        return Err(e);
    }
    if damaged.is_empty() {
        return Ok(());
    }
    manifest.complete = false;
    manifest.save(out)?;
    for note in damaged {
        progress(CollectProgress {
            maps_done: 0,
            maps_total: manifest.map_seeds.len(),
            examples: 0,
            notice: Some(format!("{note}; collecting that shard again")),
        });
    }
    Ok(())
}

/// Collects (or resumes collecting) a dataset into `out`; `make_env(seed)` builds the
/// Refuses a request that cannot be collected: settings out of range, a driver without
/// a teacher or not trained on the teacher's labels, maps beyond the training seeds.
fn check_request(request: &CollectRequest) -> Result<(), LearnError> {
    request.settings.validate()?;
    if request.driver.is_some() && request.settings.teacher.is_none() {
        return Err(LearnError::InvalidConfig {
            field: "collect.teacher".into(),
            reason: "a learned driver needs a teacher to label the states it visits".into(),
        });
    }
    if let Some(driver) = &request.driver {
        let card = &driver.model.card;
        if card.labels != Labels::Teacher {
            return Err(LearnError::InvalidConfig {
                field: "driver".into(),
                reason: format!(
                    "{} was trained on {}, but a DAgger round is driven by a model trained on \
                     the teacher's labels (`tmppi train` on a `collect --teacher` dataset)",
                    driver.model.dir.display(),
                    card.labels.describe()
                ),
            });
        }
    }
    if request.first_map + request.settings.maps > MAX_TRAINING_MAPS {
        return Err(LearnError::InvalidConfig {
            field: "collect.maps".into(),
            reason: format!("at most {MAX_TRAINING_MAPS} maps keep the seed ranges disjoint"),
        });
    }
    Ok(())
}

/// Writes shard `index` of the maps `seeds` (their examples in `results`, in order) and
/// records it in the manifest, saved.
fn save_shard(
    out: &Path,
    manifest: &mut Manifest,
    index: usize,
    seeds: Vec<u64>,
    results: &[MapExamples],
) -> Result<(), LearnError> {
    let mut shard = Examples::default();
    let mut teacher: Option<TeacherStats> = None;
    for map in results {
        shard.extend(&map.examples);
        if let Some(stats) = &map.teacher {
            teacher.get_or_insert_default().add(stats);
        }
    }
    let file = Manifest::shard_file(index);
    let sha256 = write_shard(&out.join(&file), &shard, manifest)?;
    manifest.shards.push(ShardEntry {
        index,
        file,
        map_seeds: seeds,
        examples: shard.len(),
        successes: results.iter().filter(|r| r.success).count(),
        sha256,
        teacher,
    });
    manifest.shards.sort_by_key(|s| s.index);
    manifest.save(out)?;
    Ok(())
}

/// episode of a map. Returns the manifest as it stands when it stops.
pub fn collect<E: Env>(
    request: &CollectRequest,
    out: &Path,
    make_env: impl Fn(u64) -> Result<E, EnvError> + Sync,
    progress: &(dyn Fn(CollectProgress) + Sync),
) -> Result<Manifest, LearnError> {
    check_request(request)?;
    let requested = requested_manifest(request, &make_env(TRAINING_SEED_BASE)?)?;
    let _claim = claim_folder(out, FolderKind::Dataset)?;
    let mut manifest = if out.join(MANIFEST).exists() {
        let mut on_disk = Manifest::load(out)?;
        on_disk.check_same_settings(&requested, &out.join(MANIFEST))?;
        if on_disk.complete {
            // A finished dataset is never rewritten: verified whole, or an error naming
            // the file that changed.
            Dataset::open(out).map_err(|e| match e {
                LearnError::Corrupt { path, reason } => LearnError::Corrupt {
                    path,
                    reason: format!(
                        "{reason}; the dataset is finished and is never rewritten: collect \
                         into another folder (or remove this one)"
                    ),
                },
                e => e,
            })?;
            return Ok(on_disk);
        }
        drop_damaged_shards(&mut on_disk, out, progress)?;
        on_disk
    } else {
        requested.save(out)?;
        requested
    };

    let maps_total = manifest.map_seeds.len();
    let maps_done = AtomicUsize::new(manifest.shards.iter().map(|s| s.map_seeds.len()).sum());
    let examples_done = AtomicUsize::new(manifest.examples());
    let report = || {
        progress(CollectProgress {
            maps_done: maps_done.load(Ordering::Relaxed),
            maps_total,
            examples: examples_done.load(Ordering::Relaxed),
            notice: None,
        })
    };
    report();
    let mut new_shards = 0;
    for index in 0..manifest.shard_count() {
        if manifest.shards.iter().any(|s| s.index == index) {
            continue;
        }
        if request.stop_after_shards.is_some_and(|n| new_shards >= n) {
            return Ok(manifest);
        }
        let seeds = manifest.shard_maps(index).to_vec();
        let repeat_every = request
            .settings
            .teacher
            .as_ref()
            .map_or(1, |t| t.repeat_every);
        let results: Vec<MapExamples> = seeds
            .par_iter()
            .map(|&seed| {
                crate::interrupt::check()?;
                let repeat = (seed - TRAINING_SEED_BASE).is_multiple_of(repeat_every as u64);
                let teacher = manifest.teacher.as_ref().map(|t| (t, repeat));
                let driver = request.driver.as_ref();
                let result = collect_map(
                    seed,
                    &manifest.mppi,
                    teacher,
                    manifest.features,
                    driver,
                    &make_env,
                );
                if let Ok(map) = &result {
                    maps_done.fetch_add(1, Ordering::Relaxed);
                    examples_done.fetch_add(map.examples.len(), Ordering::Relaxed);
                    report();
                }
                result
            })
            .collect::<Result<_, _>>()?;
        save_shard(out, &mut manifest, index, seeds, &results)?;
        new_shards += 1;
    }
    Ok(Dataset::finish(out, manifest)?.manifest)
}
