// Data collection end to end on tiny settings: resuming, and damaged folders.

use std::path::Path;

use crate::scratch;

use tmppi::MppiConfig;
use tmppi_envs::episode::Env;
use tmppi_envs::nav2d::{NavConfig, NavEnv};
use tmppi_learn::LearnError;
use tmppi_learn::collect::{CollectRequest, TeacherSettings, collect, collect_map};
use tmppi_learn::dataset::{
    Dataset, Manifest, NORMALISERS, Normalisers, VALIDATION_SHARE, validation_maps,
};
use tmppi_learn::features::FeatureLayout;
use tmppi_learn::profile::CollectSettings;
use tmppi_learn::record::seal;

fn request(stop_after_shards: Option<usize>) -> CollectRequest {
    let mppi = MppiConfig {
        samples: 16,
        horizon: 6,
        ..NavEnv::new(NavConfig::default(), 0).unwrap().default_mppi()
    };
    CollectRequest {
        task: "nav2d".into(),
        profile: "test".into(),
        settings: CollectSettings {
            maps: 5,
            samples: 16,
            maps_per_shard: 2,
            teacher: None,
            features: Default::default(),
        },
        mppi,
        task_config: serde_json::to_value(NavConfig::default()).unwrap(),
        stop_after_shards,
        driver: None,
        first_map: 0,
    }
}

fn run(out: &Path, request: &CollectRequest) -> Result<Manifest, LearnError> {
    collect(
        request,
        out,
        |seed| NavEnv::new(NavConfig::default(), seed),
        &|_| {},
    )
}

fn shard_bytes(dir: &Path, manifest: &Manifest) -> Vec<Vec<u8>> {
    manifest
        .shards
        .iter()
        .map(|s| std::fs::read(dir.join(&s.file)).unwrap())
        .collect()
}

#[test]
fn a_resumed_collection_equals_an_uninterrupted_one() {
    let whole = scratch("whole");
    let full = run(&whole, &request(None)).unwrap();
    assert!(full.complete);
    assert_eq!(full.shards.len(), 3);

    let parts = scratch("parts");
    let first = run(&parts, &request(Some(1))).unwrap();
    assert!(!first.complete);
    assert_eq!(first.shards.len(), 1);
    assert!(
        Dataset::open(&parts).is_err(),
        "an unfinished dataset must not open"
    );
    // A half-written file of the next shard, as a kill would leave it, is ignored.
    std::fs::write(parts.join("shard-00001.safetensors.tmp"), b"half").unwrap();
    let second = run(&parts, &request(Some(1))).unwrap();
    assert_eq!(second.shards.len(), 2);
    let done = run(&parts, &request(None)).unwrap();

    assert_eq!(done, full);
    assert_eq!(shard_bytes(&parts, &done), shard_bytes(&whole, &full));
    let (a, b) = (
        Dataset::open(&whole).unwrap(),
        Dataset::open(&parts).unwrap(),
    );
    assert_eq!(a.examples, b.examples);

    // The examples are what the manifest says: k × F features, H × m plans, steps in order.
    let m = &a.manifest;
    assert_eq!(
        (m.history, m.feature_dim, m.horizon, m.control_dim),
        (5, 33, 6, 2)
    );
    assert_eq!(a.examples.len(), full.examples());
    assert_eq!(a.examples.features.len(), a.examples.len() * 5 * 33);
    assert_eq!(a.examples.step[0], 0);
    // The first example's history is five copies of the first feature vector.
    let first_example = &a.examples.features[..5 * 33];
    assert!(
        first_example
            .chunks_exact(33)
            .all(|f| f == &first_example[..33])
    );

    // The split is by map: no map on both sides.
    let (train, val) = a.split(0.4);
    assert!(!train.is_empty() && !val.is_empty());
    let held = validation_maps(&m.map_seeds, 0.4);
    assert_eq!(held.len(), 2);
    for &i in &train {
        assert!(!held.contains(&(a.examples.map_seed[i] as u64)));
    }
    for &i in &val {
        assert!(held.contains(&(a.examples.map_seed[i] as u64)));
    }

    // The normalisers were fitted on the training split and saved beside the shards.
    let load = |dir: &Path, features: usize| {
        let path = dir.join(NORMALISERS);
        Normalisers::parse(&std::fs::read(&path).unwrap(), &path, features, 2)
    };
    let n = load(&whole, 33).unwrap();
    assert_eq!(n, load(&parts, 33).unwrap());
    assert_eq!(n, a.normalisers);
    let (train, _) = a.split(VALIDATION_SHARE);
    assert_eq!(
        n,
        Normalisers::fit(&a.manifest, &a.examples, &train).unwrap()
    );
    let mut plans: Vec<f32> = train
        .iter()
        .flat_map(|&i| a.examples.plans[i * 12..(i + 1) * 12].to_vec())
        .collect();
    n.controls.transform_rows(&mut plans);
    let mean = plans.iter().map(|&u| u as f64).sum::<f64>() / plans.len() as f64;
    assert!(plans.iter().all(|u| (0.0..=1.0).contains(u)));
    assert!(
        (mean - 0.5).abs() < 0.05,
        "normalised controls average {mean}"
    );
    let err = load(&whole, 134).unwrap_err().to_string();
    assert!(err.contains("134"), "{err}");
    std::fs::remove_dir_all(&whole).unwrap();
    std::fs::remove_dir_all(&parts).unwrap();
}

#[test]
fn a_teacher_labels_the_states_the_collecting_mppi_visits() {
    let out = scratch("collect-teacher");
    let mut req = request(None);
    req.settings.teacher = Some(TeacherSettings {
        samples: 128,
        iterations: 2,
        temperature: 1.0,
        repeat_every: 2,
    });
    let manifest = run(&out, &req).unwrap();
    let teacher = manifest.teacher.clone().expect("the teacher is recorded");
    assert_eq!((teacher.samples, teacher.iterations), (128, 2));
    let data = Dataset::open(&out).unwrap();
    // The driver is the same: the states (features) are those of the study's collection;
    // the labels are the teacher's, not the driver's plans.
    let make = |seed| NavEnv::new(NavConfig::default(), seed);
    let seed = manifest.map_seeds[0];
    let study = FeatureLayout::Absolute;
    let driver = collect_map(seed, &manifest.mppi, None, study, None, &make).unwrap();
    let teach = Some((&teacher, true));
    let taught = collect_map(seed, &manifest.mppi, teach, study, None, &make).unwrap();
    assert_eq!(driver.examples.features, taught.examples.features);
    assert_ne!(driver.examples.plans, taught.examples.plans);
    let rows = driver.examples.len();
    assert_eq!(
        data.examples.features[..driver.examples.features.len()],
        driver.examples.features[..]
    );
    assert_eq!(
        data.examples.plans[..taught.examples.plans.len()],
        taught.examples.plans[..]
    );
    // Every label is counted; maps 0, 2 and 4 are labelled twice.
    let stats = taught.teacher.unwrap();
    assert_eq!((stats.labels, stats.pairs), (rows, rows));
    let labels: usize = manifest
        .shards
        .iter()
        .map(|s| s.teacher.as_ref().unwrap().labels)
        .sum();
    assert_eq!(labels, data.examples.len());
    let pairs: usize = manifest
        .shards
        .iter()
        .map(|s| s.teacher.as_ref().unwrap().pairs)
        .sum();
    assert!(pairs > 0 && pairs < labels);
    let share = stats.explainable_share().unwrap();
    assert!(share < 1.0 && share > -1.0, "{share}");
    // A teacher that cannot exist is refused before anything is written.
    let mut bad = request(None);
    bad.settings.teacher = Some(TeacherSettings {
        samples: 0,
        ..req.settings.teacher.clone().unwrap()
    });
    let err = run(&scratch("collect-bad-teacher"), &bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("collect.teacher.samples"), "{err}");
}

#[test]
fn other_arguments_for_an_existing_folder_are_refused() {
    let out = scratch("mismatch");
    run(&out, &request(Some(1))).unwrap();
    let mut other = request(None);
    other.settings.samples = 32;
    let err = run(&out, &other).unwrap_err().to_string();
    assert!(err.contains("`mppi.samples` is 16 on disk but 32"), "{err}");
    let mut other = request(None);
    other.settings.maps = 7;
    let err = run(&out, &other).unwrap_err().to_string();
    assert!(err.contains("map_seeds"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn damaged_folders_give_clear_errors() {
    let out = scratch("damaged");
    let manifest = run(&out, &request(None)).unwrap();
    let shard = out.join(&manifest.shards[1].file);

    // A truncated shard, and one with a byte flipped inside a tensor: both parse as far
    // as safetensors goes, or not, but neither matches its recorded SHA-256.
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() / 2]).unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(
        err.contains("shard-00001.safetensors") && err.contains("SHA-256"),
        "{err}"
    );
    let mut flipped = bytes.clone();
    let last = flipped.len() - 5;
    flipped[last] ^= 0x01;
    std::fs::write(&shard, &flipped).unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(
        err.contains("shard-00001.safetensors") && err.contains("SHA-256"),
        "{err}"
    );
    // A finished dataset is never rewritten: `collect` names the damaged shard.
    let err = run(&out, &request(None)).unwrap_err().to_string();
    assert!(
        err.contains("shard-00001.safetensors") && err.contains("never rewritten"),
        "{err}"
    );
    assert_eq!(std::fs::read(&shard).unwrap(), flipped);
    // In an unfinished one, `collect` takes the damaged shard off the manifest, says
    // so, and collects it again: the folder is as an uninterrupted run left it.
    // (Edited by hand, the manifest is believed only once sealed again.)
    let path = out.join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let unfinished = text.replace("\"complete\": true", "\"complete\": false");
    std::fs::write(&path, &unfinished).unwrap();
    let err = run(&out, &request(None)).unwrap_err().to_string();
    assert!(
        err.contains("manifest.json") && err.contains("does not match the SHA-256"),
        "{err}"
    );
    let value: serde_json::Value = serde_json::from_str(&unfinished).unwrap();
    std::fs::write(&path, seal(&value, "manifest").unwrap()).unwrap();
    let notices = std::sync::Mutex::new(Vec::new());
    let repaired = collect(
        &request(None),
        &out,
        |seed| NavEnv::new(NavConfig::default(), seed),
        &|p| {
            if let Some(n) = p.notice {
                notices.lock().unwrap().push(n);
            }
        },
    )
    .unwrap();
    let notices = notices.into_inner().unwrap();
    assert_eq!(notices.len(), 1, "{notices:?}");
    assert!(notices[0].contains("shard-00001.safetensors") && notices[0].contains("again"));
    assert_eq!(repaired, manifest);
    assert_eq!(std::fs::read(&shard).unwrap(), bytes);
    // A missing listed shard: named in a finished dataset, collected again in an
    // unfinished one.
    std::fs::remove_file(&shard).unwrap();
    let err = run(&out, &request(None)).unwrap_err().to_string();
    assert!(err.contains("shard-00001.safetensors"), "{err}");
    let text = std::fs::read_to_string(&path).unwrap();
    let value: serde_json::Value =
        serde_json::from_str(&text.replace("\"complete\": true", "\"complete\": false")).unwrap();
    std::fs::write(&path, seal(&value, "manifest").unwrap()).unwrap();
    assert_eq!(run(&out, &request(None)).unwrap(), manifest);
    assert_eq!(std::fs::read(&shard).unwrap(), bytes);
    // Another task's request for the folder is named by its task first.
    let mut racing = request(None);
    racing.task = "racing".into();
    let err = run(&out, &racing).unwrap_err().to_string();
    assert!(err.contains("`task` is nav2d on disk but racing"), "{err}");

    // Manifest entries that name a file outside the folder, or leave shards out of a
    // complete manifest.
    let mut outside = manifest.clone();
    outside.shards[0].file = "../other/shard-00000.safetensors".into();
    outside.save(&out).unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(
        err.contains("../other") && err.contains("its file is"),
        "{err}"
    );
    let mut short = manifest.clone();
    short.shards.pop();
    short.save(&out).unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(
        err.contains("marked complete but lists 2 of its 3 shards"),
        "{err}"
    );

    // A shard whose shapes disagree with the manifest.
    std::fs::write(&shard, &bytes).unwrap();
    let mut wrong = manifest.clone();
    wrong.feature_dim = 34;
    wrong.save(&out).unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(err.contains("features") && err.contains("34"), "{err}");

    // A manifest of another format version, and one that is not JSON.
    let mut wrong = manifest.clone();
    wrong.format_version = 99;
    wrong.save(&out).unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(err.contains("format version 99"), "{err}");
    std::fs::write(out.join("manifest.json"), "{ not json").unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(err.contains("manifest.json"), "{err}");

    // A missing shard.
    manifest.save(&out).unwrap();
    std::fs::remove_file(&shard).unwrap();
    let err = Dataset::open(&out).unwrap_err().to_string();
    assert!(err.contains("shard-00001.safetensors"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn datasets_on_disjoint_maps_aggregate_and_others_are_refused() {
    let (a, b, c) = (scratch("agg-a"), scratch("agg-b"), scratch("agg-c"));
    run(&a, &request(None)).unwrap();
    let mut on_later_maps = request(None);
    on_later_maps.first_map = 5;
    run(&b, &on_later_maps).unwrap();
    let (da, db) = (Dataset::open(&a).unwrap(), Dataset::open(&b).unwrap());
    let n = da.examples.len() + db.examples.len();
    let all = Dataset::aggregate(vec![da, db]).unwrap();
    assert_eq!(all.examples.len(), n);
    assert_eq!(all.manifest.map_seeds.len(), 10);
    assert_eq!(all.more, vec![b.clone()]);
    // The same maps twice.
    let twice = vec![Dataset::open(&a).unwrap(), Dataset::open(&a).unwrap()];
    let err = Dataset::aggregate(twice).unwrap_err().to_string();
    assert!(err.contains("disjoint"), "{err}");
    // Another kind of labels: a teacher's dataset.
    let mut taught = request(None);
    taught.first_map = 10;
    taught.settings.teacher = Some(TeacherSettings {
        samples: 32,
        iterations: 1,
        temperature: 1.0,
        repeat_every: 5,
    });
    run(&c, &taught).unwrap();
    let mixed = vec![Dataset::open(&a).unwrap(), Dataset::open(&c).unwrap()];
    let err = Dataset::aggregate(mixed).unwrap_err().to_string();
    assert!(err.contains("teacher"), "{err}");
}

/// Issue 38, "the manifest's metadata is not checksummed": an edited `samples`,
/// `successes` or `examples` was believed; the manifest carries the SHA-256 of its
/// content, checked whenever it is read.
#[test]
fn the_manifests_metadata_is_covered_by_its_checksum() {
    let out = scratch("sealed");
    run(&out, &request(None)).unwrap();
    Dataset::open(&out).unwrap();
    let path = out.join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let manifest: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(manifest["content_sha256"].is_string(), "{text}");
    type Edit = fn(&mut serde_json::Value);
    let edits: [(&str, Edit); 4] = [
        ("samples", |m| m["mppi"]["samples"] = 1000.into()),
        ("successes", |m| m["shards"][0]["successes"] = 2.into()),
        ("examples", |m| m["shards"][1]["examples"] = 1.into()),
        ("profile", |m| m["profile"] = "paper".into()),
    ];
    for (what, edit) in edits {
        let mut edited = manifest.clone();
        edit(&mut edited);
        std::fs::write(&path, serde_json::to_string_pretty(&edited).unwrap()).unwrap();
        for err in [
            Dataset::open(&out).err().map(|e| e.to_string()),
            run(&out, &request(None)).err().map(|e| e.to_string()),
        ] {
            let err = err.unwrap_or_else(|| panic!("{what}: an edited manifest was believed"));
            assert!(
                err.contains("manifest.json")
                    && err.contains("does not match the SHA-256 it records"),
                "{what}: {err}"
            );
        }
    }
    // The checksum taken away: refused too.
    let mut bare = manifest.clone();
    bare.as_object_mut().unwrap().remove("content_sha256");
    std::fs::write(&path, serde_json::to_string_pretty(&bare).unwrap()).unwrap();
    let err = Dataset::open(&out).err().unwrap().to_string();
    assert!(
        err.contains("records no SHA-256 of its own content"),
        "{err}"
    );
    // Laid out otherwise but saying the same: read.
    std::fs::write(&path, serde_json::to_string(&manifest).unwrap()).unwrap();
    Dataset::open(&out).unwrap();
}

/// Issue 38, "a wrong hint": an input dataset that does not fit was refused with the
/// output folder's hint ("use another output folder or the same arguments"); the way
/// out is other inputs.
#[test]
fn a_wrong_hint_input_datasets_that_do_not_fit_name_other_inputs() {
    let (a, c) = (scratch("hint-a"), scratch("hint-c"));
    run(&a, &request(None)).unwrap();
    let mut other = request(None);
    other.first_map = 5;
    other.settings.samples = 24;
    run(&c, &other).unwrap();
    // Another task's dataset.
    let mut racing = Dataset::open(&c).unwrap();
    racing.manifest.task = "racing".into();
    let refused = |parts: Vec<Dataset>| match Dataset::aggregate(parts) {
        Ok(_) => panic!("aggregated"),
        Err(e) => e.to_string(),
    };
    let err = refused(vec![Dataset::open(&a).unwrap(), racing]);
    assert!(
        err.contains(&format!(
            "the dataset {} was collected for `racing`, but {} for `nav2d`",
            c.display(),
            a.display()
        )) && err.contains("train each on its own, or collect one for `nav2d`")
            && !err.contains("output folder"),
        "{err}"
    );
    // Other settings.
    let err = refused(vec![Dataset::open(&a).unwrap(), Dataset::open(&c).unwrap()]);
    assert!(
        err.contains("`mppi.samples` = 24") && err.contains("collect it again"),
        "{err}"
    );
    assert!(!err.contains("output folder"), "{err}");
}
