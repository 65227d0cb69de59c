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
use tmppi::{Dynamics, Mppi, MppiConfig, Real};
use tmppi_envs::EnvError;
use tmppi_envs::episode::{Env, Observer, Policy, run_episode};

use crate::dataset::{
    Dataset, Examples, FORMAT_VERSION, MANIFEST, MAX_TRAINING_MAPS, Manifest, NORMALISERS,
    Normalisers, ShardEntry, TRAINING_SEED_BASE, VALIDATION_SHARE, write_shard,
};
use crate::files::{FolderKind, FolderLock, claim_folder, read_verified};
use crate::history::FeatureHistory;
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
}

impl Default for CollectSettings {
    fn default() -> Self {
        Self {
            maps: 40,
            samples: 300,
            maps_per_shard: 4,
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

/// Records the feature history and MPPI's plan at every step of an episode.
struct Recorder {
    history: FeatureHistory,
    current: Vec<Real>,
    seed: i64,
    examples: Examples,
}

impl<E: Env, P: Policy<E>> Observer<E, P> for Recorder {
    fn on_plan(&mut self, index: usize, env: &E, policy: &P) {
        env.features(&mut self.current);
        self.history.push(&self.current);
        self.examples
            .features
            .extend_from_slice(self.history.window());
        self.examples
            .plans
            .extend_from_slice(&policy.solution().plan);
        self.examples.map_seed.push(self.seed);
        self.examples.step.push(index as i64);
    }
}

/// Runs MPPI on one map and returns its examples (feature history → plan, at every
/// step) and whether the episode succeeded.
pub fn collect_map<E: Env>(
    seed: u64,
    mppi: &MppiConfig,
    make_env: &(impl Fn(u64) -> Result<E, EnvError> + Sync),
) -> Result<(Examples, bool), LearnError> {
    let mut env = make_env(seed)?;
    let mut planner = Mppi::new(
        mppi.clone(),
        env.dynamics(),
        env.planning_cost(mppi.horizon),
    )?;
    Policy::<E>::reset(&mut planner, seed);
    let mut recorder = Recorder {
        history: FeatureHistory::new(HISTORY, env.feature_dim()),
        current: vec![0.0; env.feature_dim()],
        seed: seed as i64,
        examples: Examples::default(),
    };
    let outcome = run_episode(&mut env, &mut planner, &mut [&mut recorder])?;
    Ok((recorder.examples, outcome.success()))
}

/// The manifest a request asks for, before any shard exists.
fn requested_manifest<E: Env>(request: &CollectRequest, probe: &E) -> Manifest {
    Manifest {
        format_version: FORMAT_VERSION,
        task: request.task.clone(),
        profile: request.profile.clone(),
        feature_dim: probe.feature_dim(),
        history: HISTORY,
        horizon: request.mppi.horizon,
        control_dim: probe.dynamics().control_dim(),
        mppi: MppiConfig {
            samples: request.settings.samples,
            ..request.mppi.clone()
        },
        task_config: request.task_config.clone(),
        map_seeds: (0..request.settings.maps as u64)
            .map(|i| TRAINING_SEED_BASE + i)
            .collect(),
        maps_per_shard: request.settings.maps_per_shard,
        shards: Vec::new(),
        complete: false,
    }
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
        |entry| match read_verified(&out.join(&entry.file), &entry.sha256) {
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
/// episode of a map. Returns the manifest as it stands when it stops.
pub fn collect<E: Env>(
    request: &CollectRequest,
    out: &Path,
    make_env: impl Fn(u64) -> Result<E, EnvError> + Sync,
    progress: &(dyn Fn(CollectProgress) + Sync),
) -> Result<Manifest, LearnError> {
    request.settings.validate()?;
    if request.settings.maps > MAX_TRAINING_MAPS {
        return Err(LearnError::InvalidConfig {
            field: "collect.maps".into(),
            reason: format!("at most {MAX_TRAINING_MAPS} maps keep the seed ranges disjoint"),
        });
    }
    let requested = requested_manifest(request, &make_env(TRAINING_SEED_BASE)?);
    claim_folder(out, FolderKind::Dataset)?;
    let _lock = FolderLock::acquire(out)?;
    let mut manifest = if out.join(MANIFEST).exists() {
        let mut on_disk = Manifest::load(out)?;
        on_disk.check_same_settings(&requested, &out.join(MANIFEST))?;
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
        let results: Vec<(Examples, bool)> = seeds
            .par_iter()
            .map(|&seed| {
                let result = collect_map(seed, &manifest.mppi, &make_env);
                if let Ok((examples, _)) = &result {
                    maps_done.fetch_add(1, Ordering::Relaxed);
                    examples_done.fetch_add(examples.len(), Ordering::Relaxed);
                    report();
                }
                result
            })
            .collect::<Result<_, _>>()?;
        let mut shard = Examples::default();
        for (examples, _) in &results {
            shard.extend(examples);
        }
        let file = Manifest::shard_file(index);
        let sha256 = write_shard(&out.join(&file), &shard, &manifest)?;
        manifest.shards.push(ShardEntry {
            index,
            file,
            map_seeds: seeds,
            examples: shard.len(),
            successes: results.iter().filter(|r| r.1).count(),
            sha256,
        });
        manifest.shards.sort_by_key(|s| s.index);
        manifest.save(out)?;
        new_shards += 1;
    }
    manifest.complete = true;
    manifest.save(out)?;
    // Read it all back once (a shard that does not load is found now, not at training)
    // and fit the normalisers on the training split.
    let data = Dataset::open(out)?;
    let (train, _) = data.split(VALIDATION_SHARE);
    Normalisers::fit(&data, &train)?.save(&out.join(NORMALISERS))?;
    Ok(manifest)
}
