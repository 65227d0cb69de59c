//! The dataset on disk: safetensors shards plus a JSON manifest.
//!
//! A dataset folder holds `manifest.json` and `shard-NNNNN.safetensors` files. Each
//! shard holds the examples of a few maps:
//!
//! | tensor | dtype | shape | what |
//! |---|---|---|---|
//! | `features` | F32 | N × k × F | the feature history, oldest first |
//! | `plans` | F32 | N × H × m | the plan U* MPPI produced |
//! | `map_seed` | I64 | N | the map (episode seed) of each example |
//! | `step` | I64 | N | the control step of each example |
//!
//! numpy reads a shard with the `safetensors` package:
//! `safetensors.numpy.load_file("shard-00000.safetensors")`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::features::FeatureLayout;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use tmppi::noise::mix64;
use tmppi::{MppiConfig, Real};

use crate::LearnError;
use crate::files::{cap, read_verified, sha256_hex, write_atomic};
use crate::normalise::QuantileNormaliser;

/// Version of the on-disk format; a folder of another version is refused. (4: the
/// manifest carries the SHA-256 of its own content, [`crate::record`].)
pub const FORMAT_VERSION: u32 = 4;
/// File name of the manifest.
pub const MANIFEST: &str = "manifest.json";
/// File name of the normalisers fitted on the training split.
pub const NORMALISERS: &str = "normaliser.json";
/// Seed of training map i: `TRAINING_SEED_BASE + i`.
pub const TRAINING_SEED_BASE: u64 = 100_000;
/// Seed of evaluation map i: `EVALUATION_SEED_BASE + i` (disjoint from training).
pub const EVALUATION_SEED_BASE: u64 = 1_000_000;
/// Share of the maps held out for validation (the study's 10%).
pub const VALIDATION_SHARE: f64 = 0.1;
/// The most training maps, so the two seed ranges never meet.
pub const MAX_TRAINING_MAPS: usize = (EVALUATION_SEED_BASE - TRAINING_SEED_BASE) as usize;

/// One finished shard, as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardEntry {
    /// Position of the shard (shard i holds maps i·s .. (i+1)·s).
    pub index: usize,
    /// File name inside the dataset folder.
    pub file: String,
    /// The maps it holds.
    pub map_seeds: Vec<u64>,
    /// Examples in it.
    pub examples: usize,
    /// Maps whose episode succeeded.
    pub successes: usize,
    /// The SHA-256 of the file as written (64 hex digits), checked whenever it is read.
    pub sha256: String,
    /// What labelling its maps with the teacher measured (datasets with a teacher).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<TeacherStats>,
}

/// What labelling one shard's maps with the teacher measured: sums, so shards add up.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TeacherStats {
    /// States labelled.
    pub labels: usize,
    /// Of them, states where no teacher sample had a finite cost, so the label is the
    /// teacher's previous plan.
    #[serde(default)]
    pub no_finite_cost: usize,
    /// Σ of the teacher's effective sample size (last iteration).
    pub ess_sum: f64,
    /// Σ of the teacher's planning time (s).
    pub seconds: f64,
    /// States labelled twice (by the second teacher).
    pub pairs: usize,
    /// Per control entry of the plan (H × m): Σ (label − second label)² over the pairs.
    pub pair_sq_diff: Vec<f64>,
    /// Per control entry: Σ label over the pairs.
    pub pair_sum: Vec<f64>,
    /// Per control entry: Σ label² over the pairs.
    pub pair_sq_sum: Vec<f64>,
}

impl TeacherStats {
    /// Adds `other` in.
    pub fn add(&mut self, other: &TeacherStats) {
        self.labels += other.labels;
        self.no_finite_cost += other.no_finite_cost;
        self.ess_sum += other.ess_sum;
        self.seconds += other.seconds;
        self.pairs += other.pairs;
        for (a, b) in [
            (&mut self.pair_sq_diff, &other.pair_sq_diff),
            (&mut self.pair_sum, &other.pair_sum),
            (&mut self.pair_sq_sum, &other.pair_sq_sum),
        ] {
            a.resize(b.len().max(a.len()), 0.0);
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
    }

    /// The share of the label variance that the labelling noise leaves explainable,
    /// 1 − ½ E[(a − b)²] / Var(a), averaged over the plan's entries: the best R² any
    /// model of these labels can reach (None without pairs).
    pub fn explainable_share(&self) -> Option<f64> {
        let n = self.pairs as f64;
        if self.pairs < 2 {
            return None;
        }
        let shares: Vec<f64> = (0..self.pair_sum.len())
            .filter_map(|j| {
                let mean = self.pair_sum[j] / n;
                let var = self.pair_sq_sum[j] / n - mean * mean;
                (var > 1e-12).then(|| 1.0 - 0.5 * self.pair_sq_diff[j] / n / var)
            })
            .collect();
        (!shares.is_empty()).then(|| shares.iter().sum::<f64>() / shares.len() as f64)
    }
}

/// The driver a dataset was collected with, in its manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverRecord {
    /// The model folder.
    pub model: String,
    /// The SHA-256 of its `config.json` (which holds its files' checksums).
    pub config_sha256: String,
    /// K it planned with.
    pub samples: usize,
}

/// What a dataset folder holds and how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// `nav2d` or `racing`.
    pub task: String,
    /// The profile the settings came from.
    pub profile: String,
    /// F: length of one feature vector.
    pub feature_dim: usize,
    /// The feature layout (the study's unless recorded).
    #[serde(default, skip_serializing_if = "FeatureLayout::is_absolute")]
    pub features: FeatureLayout,
    /// k: feature vectors per example.
    pub history: usize,
    /// H: steps of a plan.
    pub horizon: usize,
    /// m: controls per step.
    pub control_dim: usize,
    /// The MPPI settings of the collection (the planner that drives the episodes).
    pub mppi: MppiConfig,
    /// The teacher's MPPI settings, when a stronger planner than the driver labels the
    /// visited states (absent: the labels are the driver's own plans, as in the study).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<MppiConfig>,
    /// Every how many maps a second teacher relabelled the states (with a teacher).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher_repeat_every: Option<usize>,
    /// The learned controller that drove the episodes (a DAgger round; absent: MPPI).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub driver: Option<DriverRecord>,
    /// The task's settings.
    pub task_config: serde_json::Value,
    /// The training maps, in order.
    pub map_seeds: Vec<u64>,
    /// Maps per shard.
    pub maps_per_shard: usize,
    /// The finished shards.
    pub shards: Vec<ShardEntry>,
    /// The SHA-256 of `normaliser.json`, fitted once every shard is in (a complete
    /// dataset always has it; it is checked whenever the normalisers are read).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normalisers_sha256: Option<String>,
    /// Whether every shard is finished (and the normalisers fitted).
    pub complete: bool,
}

impl Manifest {
    /// Number of shards when complete.
    pub fn shard_count(&self) -> usize {
        self.map_seeds.len().div_ceil(self.maps_per_shard)
    }

    /// The most bytes the shard `entry` can hold: its examples' tensors (features, plans,
    /// map seeds, steps) and a safetensors header of at most 64 KiB; a shard is read no
    /// further ([`crate::files::read_capped`]).
    pub fn shard_cap(&self, entry: &ShardEntry) -> u64 {
        let per_example =
            4 * (self.history * self.feature_dim + self.horizon * self.control_dim) + 16;
        (entry.examples as u64)
            .saturating_mul(per_example as u64)
            .saturating_add(64 << 10)
    }

    /// The maps of shard `index`.
    pub fn shard_maps(&self, index: usize) -> &[u64] {
        let start = index * self.maps_per_shard;
        let end = (start + self.maps_per_shard).min(self.map_seeds.len());
        &self.map_seeds[start..end]
    }

    /// Examples in the finished shards.
    pub fn examples(&self) -> usize {
        self.shards.iter().map(|s| s.examples).sum()
    }

    /// The file name of shard `index`.
    pub fn shard_file(index: usize) -> String {
        format!("shard-{index:05}.safetensors")
    }

    /// Checks that an existing folder's manifest was made with the same settings as
    /// `requested`; names the first field that differs.
    pub fn check_same_settings(&self, requested: &Manifest, path: &Path) -> Result<(), LearnError> {
        let mismatch = |field: &str, on_disk: String, wanted: String| {
            Err(LearnError::Mismatch {
                path: path.to_path_buf(),
                field: field.into(),
                on_disk,
                requested: wanted,
            })
        };
        if self.task != requested.task {
            return mismatch("task", self.task.clone(), requested.task.clone());
        }
        if self.map_seeds != requested.map_seeds {
            return mismatch(
                "map_seeds",
                format!(
                    "{} maps from {:?}",
                    self.map_seeds.len(),
                    self.map_seeds.first()
                ),
                format!(
                    "{} maps from {:?}",
                    requested.map_seeds.len(),
                    requested.map_seeds.first()
                ),
            );
        }
        // Everything else but the progress, field by field (`mppi.samples`, …).
        let settings = |m: &Manifest| Manifest {
            map_seeds: Vec::new(),
            shards: Vec::new(),
            normalisers_sha256: None,
            complete: false,
            ..m.clone()
        };
        match crate::first_difference(&settings(self), &settings(requested)) {
            Some((field, on_disk, wanted)) => mismatch(&field, on_disk, wanted),
            None => Ok(()),
        }
    }

    /// Reads and checks `DIR/manifest.json`.
    pub fn load(dir: &Path) -> Result<Self, LearnError> {
        let path = dir.join(MANIFEST);
        let text = crate::files::read_text_capped(&path, cap::RECORD)?;
        crate::check_format_version(&text, &path, FORMAT_VERSION, "dataset")?;
        let manifest: Manifest = crate::record::open(
            &text,
            &path,
            "collect the dataset again (into a new folder)",
        )?;
        if manifest.maps_per_shard == 0 || manifest.history == 0 || manifest.horizon == 0 {
            return Err(LearnError::Corrupt {
                path,
                reason: "maps_per_shard, history and horizon must be at least 1".into(),
            });
        }
        manifest
            .check_shard_list()
            .map_err(|reason| LearnError::Corrupt { path, reason })?;
        Ok(manifest)
    }

    /// Checks the listed shards: each names its own file in this folder (nothing outside
    /// it), for a shard the manifest has, once; a complete manifest lists every shard.
    fn check_shard_list(&self) -> Result<(), String> {
        let count = self.shard_count();
        let mut seen = BTreeSet::new();
        for entry in &self.shards {
            if entry.index >= count {
                return Err(format!(
                    "lists shard {} but the dataset has {count} shards",
                    entry.index
                ));
            }
            if entry.file != Self::shard_file(entry.index) {
                return Err(format!(
                    "shard {} is listed as `{}`; its file is `{}` in the dataset folder",
                    entry.index,
                    entry.file,
                    Self::shard_file(entry.index)
                ));
            }
            if !seen.insert(entry.index) {
                return Err(format!("lists shard {} twice", entry.index));
            }
        }
        if self.complete && seen.len() != count {
            return Err(format!(
                "is marked complete but lists {} of its {count} shards",
                seen.len()
            ));
        }
        if self.complete && self.normalisers_sha256.is_none() {
            return Err(format!(
                "is marked complete but records no checksum of its `{NORMALISERS}`"
            ));
        }
        Ok(())
    }

    /// Writes `DIR/manifest.json` atomically, sealed with the SHA-256 of its content
    /// ([`crate::record`]).
    pub fn save(&self, dir: &Path) -> Result<(), LearnError> {
        let path = dir.join(MANIFEST);
        let text = crate::record::seal(self, &path.display().to_string())?;
        write_atomic(&path, text.as_bytes())
    }
}

/// The examples of some maps, in memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Examples {
    /// N × k × F.
    pub features: Vec<Real>,
    /// N × H × m.
    pub plans: Vec<Real>,
    /// N map seeds.
    pub map_seed: Vec<i64>,
    /// N control steps.
    pub step: Vec<i64>,
}

impl Examples {
    /// Number of examples.
    pub fn len(&self) -> usize {
        self.map_seed.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.map_seed.is_empty()
    }

    /// Appends `other`.
    pub fn extend(&mut self, other: &Examples) {
        self.features.extend_from_slice(&other.features);
        self.plans.extend_from_slice(&other.plans);
        self.map_seed.extend_from_slice(&other.map_seed);
        self.step.extend_from_slice(&other.step);
    }
}

fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> TensorView<'_> {
    TensorView::new(dtype, shape, data).expect("shape and data agree")
}

fn bytes_of_f32(v: &[Real]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn bytes_of_i64(v: &[i64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes the examples of one shard to `path` atomically; returns the file's SHA-256
/// for the manifest.
pub fn write_shard(
    path: &Path,
    examples: &Examples,
    manifest: &Manifest,
) -> Result<String, LearnError> {
    let n = examples.len();
    let (k, f, h, m) = (
        manifest.history,
        manifest.feature_dim,
        manifest.horizon,
        manifest.control_dim,
    );
    assert_eq!(
        examples.features.len(),
        n * k * f,
        "features of the wrong size"
    );
    assert_eq!(examples.plans.len(), n * h * m, "plans of the wrong size");
    let features = bytes_of_f32(&examples.features);
    let plans = bytes_of_f32(&examples.plans);
    let seeds = bytes_of_i64(&examples.map_seed);
    let steps = bytes_of_i64(&examples.step);
    let tensors = vec![
        ("features", view(Dtype::F32, vec![n, k, f], &features)),
        ("plans", view(Dtype::F32, vec![n, h, m], &plans)),
        ("map_seed", view(Dtype::I64, vec![n], &seeds)),
        ("step", view(Dtype::I64, vec![n], &steps)),
    ];
    let bytes = safetensors::serialize(tensors, None).map_err(|e| LearnError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("cannot serialise: {e}"),
    })?;
    write_atomic(path, &bytes)?;
    Ok(sha256_hex(&bytes))
}

/// Reads the shard `entry` of the dataset in `dir`, checks its SHA-256 and its contents
/// against the manifest.
pub fn read_shard(
    dir: &Path,
    manifest: &Manifest,
    entry: &ShardEntry,
) -> Result<Examples, LearnError> {
    let path = &dir.join(&entry.file);
    let expected = entry.examples;
    let bytes = read_verified(path, &entry.sha256, manifest.shard_cap(entry))?;
    let corrupt = |reason: String| LearnError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let tensors = SafeTensors::deserialize(&bytes)
        .map_err(|e| corrupt(format!("not a readable safetensors file: {e}")))?;
    let (k, f, h, m) = (
        manifest.history,
        manifest.feature_dim,
        manifest.horizon,
        manifest.control_dim,
    );
    let get = |name: &str, dtype: Dtype, shape: Vec<usize>| -> Result<Vec<u8>, LearnError> {
        let t = tensors
            .tensor(name)
            .map_err(|_| corrupt(format!("tensor `{name}` is missing")))?;
        if t.dtype() != dtype || t.shape() != shape.as_slice() {
            return Err(corrupt(format!(
                "tensor `{name}` is {:?} {:?}, the manifest says {dtype:?} {shape:?}",
                t.dtype(),
                t.shape()
            )));
        }
        Ok(t.data().to_vec())
    };
    let n = expected;
    let to_f32 = |b: Vec<u8>| -> Vec<Real> {
        b.chunks_exact(4)
            .map(|c| Real::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect()
    };
    let to_i64 = |b: Vec<u8>| -> Vec<i64> {
        b.chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect()
    };
    let examples = Examples {
        features: to_f32(get("features", Dtype::F32, vec![n, k, f])?),
        plans: to_f32(get("plans", Dtype::F32, vec![n, h, m])?),
        map_seed: to_i64(get("map_seed", Dtype::I64, vec![n])?),
        step: to_i64(get("step", Dtype::I64, vec![n])?),
    };
    if let Some(bad) = examples
        .features
        .iter()
        .chain(&examples.plans)
        .find(|x| !x.is_finite())
    {
        return Err(corrupt(format!("holds a non-finite value {bad}")));
    }
    Ok(examples)
}

/// Every example of the shards `manifest` lists, each shard checked against its
/// checksum and its map list.
fn read_examples(dir: &Path, manifest: &Manifest) -> Result<Examples, LearnError> {
    let mut examples = Examples::default();
    for shard in &manifest.shards {
        let part = read_shard(dir, manifest, shard)?;
        let listed: BTreeSet<u64> = shard.map_seeds.iter().copied().collect();
        if let Some(s) = part
            .map_seed
            .iter()
            .find(|&&s| !listed.contains(&(s as u64)))
        {
            return Err(LearnError::Corrupt {
                path: dir.join(&shard.file),
                reason: format!("holds map {s}, which the manifest does not list for it"),
            });
        }
        examples.extend(&part);
    }
    Ok(examples)
}

/// A whole dataset in memory.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The manifest.
    pub manifest: Manifest,
    /// Every example, shard by shard.
    pub examples: Examples,
    /// The folder (the first one's, for an aggregate: its normalisers are used).
    pub dir: PathBuf,
    /// The normalisers fitted on its training split (verified against the manifest).
    pub normalisers: Normalisers,
    /// The further folders of an aggregate ([`Dataset::aggregate`]).
    pub more: Vec<PathBuf>,
    /// The identity of each folder's manifest ([`crate::record::identity`]), the first
    /// one's first: the content a model trained on them records (the manifest lists
    /// every shard's and the normalisers' SHA-256).
    pub manifests_sha256: Vec<String>,
}

impl Dataset {
    /// The union of datasets of the same task, shapes, features, collecting MPPI and
    /// teacher on disjoint maps (DAgger's aggregated data): the first one's manifest
    /// with every map (its shard list stays the first one's), every example in order.
    /// Training uses the first one's normalisers, so states beyond its quantiles are
    /// clamped to [0, 1].
    pub fn aggregate(parts: Vec<Dataset>) -> Result<Self, LearnError> {
        let mut parts = parts.into_iter();
        let Some(mut all) = parts.next() else {
            return Err(LearnError::InvalidConfig {
                field: "data".into(),
                reason: "no dataset to train on".into(),
            });
        };
        let mut seeds: BTreeSet<u64> = all.manifest.map_seeds.iter().copied().collect();
        for part in parts {
            let (a, b) = (&all.manifest, &part.manifest);
            // Everything that makes the examples alike must agree; the maps, the
            // shards, the driver and the profile may differ.
            let alike = |m: &Manifest| Manifest {
                profile: String::new(),
                map_seeds: Vec::new(),
                shards: Vec::new(),
                driver: None,
                normalisers_sha256: None,
                ..m.clone()
            };
            // An input that does not fit: the way out is other inputs, never another
            // output folder.
            let unfit = |reason: String| LearnError::Unfit {
                path: part.dir.join(MANIFEST),
                reason,
            };
            if b.task != a.task {
                return Err(unfit(format!(
                    "the dataset {} was collected for `{}`, but {} for `{}`: datasets trained \
                     together are of one task; train each on its own, or collect one for `{}`",
                    part.dir.display(),
                    b.task,
                    all.dir.display(),
                    a.task,
                    a.task
                )));
            }
            if let Some((field, here, there)) = crate::first_difference(&alike(b), &alike(a)) {
                return Err(unfit(format!(
                    "the dataset {} was collected with `{field}` = {here}, but {} with {there}: \
                     datasets trained together differ only in their maps; collect it again \
                     with the settings of {}, or train each on its own",
                    part.dir.display(),
                    all.dir.display(),
                    all.dir.display()
                )));
            }
            if let Some(s) = b.map_seeds.iter().find(|s| seeds.contains(s)) {
                return Err(LearnError::InvalidConfig {
                    field: "data".into(),
                    reason: format!(
                        "map {s} is in {} and in an earlier dataset: aggregated datasets need disjoint maps",
                        part.dir.display()
                    ),
                });
            }
            seeds.extend(b.map_seeds.iter().copied());
            all.manifest.map_seeds.extend(b.map_seeds.iter().copied());
            all.examples.extend(&part.examples);
            all.more.push(part.dir);
            all.manifests_sha256.extend(part.manifests_sha256);
        }
        Ok(all)
    }

    /// Opens a complete dataset folder: the manifest, every shard it lists and the
    /// normalisers, each checked against its checksum.
    pub fn open(dir: &Path) -> Result<Self, LearnError> {
        let manifest = Manifest::load(dir)?;
        if !manifest.complete {
            return Err(LearnError::Corrupt {
                path: dir.join(MANIFEST),
                reason: format!(
                    "the collection is not finished ({} of {} shards): run `tmppi collect` again with the same arguments to resume",
                    manifest.shards.len(),
                    manifest.shard_count()
                ),
            });
        }
        let examples = read_examples(dir, &manifest)?;
        let path = dir.join(NORMALISERS);
        let sha256 = manifest.normalisers_sha256.as_deref().unwrap_or_default();
        let normalisers = Normalisers::parse(
            &read_verified(&path, sha256, cap::NORMALISERS)?,
            &path,
            manifest.feature_dim,
            manifest.control_dim,
        )?;
        Ok(Self {
            manifests_sha256: vec![crate::record::identity(&manifest)],
            manifest,
            examples,
            dir: dir.to_path_buf(),
            normalisers,
            more: Vec::new(),
        })
    }

    /// Finishes a dataset whose shards are all written: reads them back (a shard that
    /// does not load is found now, not at training), fits the normalisers on the
    /// training split, writes them, and saves the manifest complete with their checksum.
    pub fn finish(dir: &Path, mut manifest: Manifest) -> Result<Self, LearnError> {
        manifest.complete = false;
        let examples = read_examples(dir, &manifest)?;
        let (train, _) = split_by_map(&manifest, &examples, VALIDATION_SHARE);
        let normalisers = Normalisers::fit(&manifest, &examples, &train)?;
        let mut data = Self {
            manifest,
            examples,
            dir: dir.to_path_buf(),
            normalisers,
            more: Vec::new(),
            manifests_sha256: Vec::new(),
        };
        let sha256 = data.normalisers.save(&dir.join(NORMALISERS))?;
        data.manifest.normalisers_sha256 = Some(sha256);
        data.manifest.complete = true;
        data.manifest
            .check_shard_list()
            .map_err(|reason| LearnError::Corrupt {
                path: dir.join(MANIFEST),
                reason,
            })?;
        data.manifest.save(dir)?;
        data.manifests_sha256 = vec![crate::record::identity(&data.manifest)];
        Ok(data)
    }

    /// The deterministic split by map: `(training, validation)` example indices. A
    /// share `validation` of the maps (at least one when there are two or more), chosen
    /// by a hash of their seeds, goes to validation; no map is in both.
    pub fn split(&self, validation: f64) -> (Vec<usize>, Vec<usize>) {
        split_by_map(&self.manifest, &self.examples, validation)
    }
}

/// [`Dataset::split`] of `examples` of the maps `manifest` lists.
fn split_by_map(
    manifest: &Manifest,
    examples: &Examples,
    validation: f64,
) -> (Vec<usize>, Vec<usize>) {
    let held_out = validation_maps(&manifest.map_seeds, validation);
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (i, &s) in examples.map_seed.iter().enumerate() {
        if held_out.contains(&(s as u64)) {
            val.push(i);
        } else {
            train.push(i);
        }
    }
    (train, val)
}

/// The quantile normalisers of a dataset: one for the features (per feature) and one
/// for the controls (per control dimension, pooled over the horizon).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalisers {
    /// Per feature of the F-vector.
    pub features: QuantileNormaliser,
    /// Per control dimension.
    pub controls: QuantileNormaliser,
}

impl Normalisers {
    /// Fits both on the examples `rows` of `examples` (the training split of a dataset
    /// with `manifest`): the features on the newest feature vector of each example, the
    /// controls on every planned step.
    pub fn fit(
        manifest: &Manifest,
        examples: &Examples,
        rows: &[usize],
    ) -> Result<Self, LearnError> {
        let m = manifest;
        let (k, f, hm) = (m.history, m.feature_dim, m.horizon * m.control_dim);
        let mut features = Vec::with_capacity(rows.len() * f);
        let mut controls = Vec::with_capacity(rows.len() * hm);
        for &i in rows {
            let example = &examples.features[i * k * f..(i + 1) * k * f];
            features.extend_from_slice(&example[(k - 1) * f..]);
            controls.extend_from_slice(&examples.plans[i * hm..(i + 1) * hm]);
        }
        let q = QuantileNormaliser::MAX_QUANTILES;
        Ok(Self {
            features: QuantileNormaliser::fit(&features, f, q)?,
            controls: QuantileNormaliser::fit(&controls, m.control_dim, q)?,
        })
    }

    /// Writes them as JSON to `path` atomically; returns the SHA-256 of what was written.
    pub fn save(&self, path: &Path) -> Result<String, LearnError> {
        let text = serde_json::to_string(self).expect("normalisers serialise");
        write_atomic(path, text.as_bytes())?;
        Ok(sha256_hex(text.as_bytes()))
    }

    /// Parses them from the bytes of `path` (already verified against their checksum),
    /// checking their sizes against `feature_dim` and `control_dim`.
    pub fn parse(
        bytes: &[u8],
        path: &Path,
        feature_dim: usize,
        control_dim: usize,
    ) -> Result<Self, LearnError> {
        let n: Normalisers = serde_json::from_slice(bytes).map_err(|e| LearnError::Parse {
            source_name: path.display().to_string(),
            message: e.to_string(),
        })?;
        if n.features.dim() != feature_dim || n.controls.dim() != control_dim {
            return Err(LearnError::Corrupt {
                path: path.to_path_buf(),
                reason: format!(
                    "normalises {} features and {} controls, but {feature_dim} and {control_dim} are needed",
                    n.features.dim(),
                    n.controls.dim()
                ),
            });
        }
        Ok(n)
    }
}

/// The maps of `seeds` held out for validation (a share `validation` of them).
pub fn validation_maps(seeds: &[u64], validation: f64) -> BTreeSet<u64> {
    let mut order: Vec<u64> = seeds.to_vec();
    order.sort_by_key(|&s| (mix64(s ^ 0x7661_6C69_6461_7465), s));
    let mut count = (validation * seeds.len() as f64).round() as usize;
    if seeds.len() >= 2 {
        count = count.clamp(1, seeds.len() - 1);
    } else {
        count = 0;
    }
    order.into_iter().take(count).collect()
}
