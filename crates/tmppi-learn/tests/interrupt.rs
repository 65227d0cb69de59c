//! A stop request ([`tmppi_learn::interrupt`], the Python module's Ctrl-C) during
//! training: between batches, after the last epoch (the autoregressive validation pass,
//! before the model card) and between the decoding steps of that pass; each leaves what
//! a killed run leaves, and the same call then finishes the model an uninterrupted run
//! makes, file for file.
//!
//! A test binary of its own, one test: the request is process-wide, and would stop the
//! other tests' training.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use tmppi::MppiConfig;
use tmppi_learn::LearnError;
use tmppi_learn::dataset::{Dataset, Examples, FORMAT_VERSION, Manifest, ShardEntry, write_shard};
use tmppi_learn::interrupt;
use tmppi_learn::model::{Architecture, Transformer, TransformerConfig};
use tmppi_learn::train::{TrainEvent, TrainRun, TrainSettings, WritePoint, train, train_with_hook};

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("tmppi-interrupt-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// 10 synthetic "maps" of 40 examples: k = 3 windows of F = 4, plans of H = 5 × m = 2.
fn dataset(dir: &Path) -> Dataset {
    let (k, f, h, m) = (3, 4, 5, 2);
    std::fs::create_dir_all(dir).unwrap();
    let seeds: Vec<u64> = (0..10).collect();
    let mut manifest = Manifest {
        format_version: FORMAT_VERSION,
        task: "synthetic".into(),
        profile: "test".into(),
        feature_dim: f,
        history: k,
        horizon: h,
        control_dim: m,
        mppi: MppiConfig::default(),
        teacher: None,
        driver: None,
        teacher_repeat_every: None,
        features: Default::default(),
        task_config: serde_json::Value::Null,
        map_seeds: seeds.clone(),
        maps_per_shard: 10,
        shards: Vec::new(),
        normalisers_sha256: None,
        complete: false,
    };
    let mut rng = tmppi::noise::Stream::new(7);
    let mut ex = Examples::default();
    for &seed in &seeds {
        for step in 0..40 {
            let x: Vec<f32> = (0..f).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
            for _ in 0..k {
                ex.features.extend_from_slice(&x);
            }
            for t in 0..h {
                ex.plans.push((x[0] + 0.2 * t as f32).tanh());
                ex.plans.push(x[1] * x[2] - 0.1 * t as f32 * x[3]);
            }
            ex.map_seed.push(seed as i64);
            ex.step.push(step);
        }
    }
    let file = Manifest::shard_file(0);
    let sha256 = write_shard(&dir.join(&file), &ex, &manifest).unwrap();
    manifest.shards.push(ShardEntry {
        index: 0,
        file,
        map_seeds: seeds,
        examples: ex.len(),
        successes: 0,
        sha256,
        teacher: None,
    });
    Dataset::finish(dir, manifest).unwrap();
    Dataset::open(dir).unwrap()
}

fn settings() -> TrainSettings {
    TrainSettings {
        architecture: Architecture::Transformer,
        d_model: 16,
        heads: 2,
        encoder_layers: 1,
        decoder_layers: 1,
        feed_forward: 32,
        dropout: 0.1,
        batch_size: 32,
        learning_rate: 2e-3,
        epochs: 3,
        patience: 100,
        seed: 3,
        huber_delta: 1.0,
    }
}

/// The folder's files by name, with what varies between runs taken out: the seconds
/// (history's and the state's `seconds`, the card's `seconds_per_epoch`) and the
/// checksums that cover them (the card's of itself and of `history.csv`).
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let path = e.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            let bytes = std::fs::read(&path).unwrap();
            let bytes = match name.as_str() {
                "config.json" | "train_state.json" => {
                    let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
                    strip_seconds(&mut v);
                    v.to_string().into_bytes()
                }
                "history.csv" => String::from_utf8(bytes)
                    .unwrap()
                    .lines()
                    .map(|l| l.rsplit_once(',').unwrap().0.to_string() + "\n")
                    .collect::<String>()
                    .into_bytes(),
                _ => bytes,
            };
            (name, bytes)
        })
        .collect();
    files.sort();
    files
}

fn strip_seconds(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(o) => {
            for key in [
                "seconds",
                "seconds_per_epoch",
                "content_sha256",
                "history.csv",
            ] {
                o.remove(key);
            }
            o.values_mut().for_each(strip_seconds);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_seconds),
        _ => {}
    }
}

#[test]
fn a_stop_request_ends_training_at_its_next_check_and_the_same_call_resumes_exactly() {
    let root = scratch("train");
    let data = dataset(&root.join("data"));
    let whole = root.join("whole");
    train(&data, &settings(), &whole, &mut |_| {}).unwrap();
    let expected = files(&whole);
    let names: Vec<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
    assert!(
        names.contains(&"config.json") && names.contains(&"model.safetensors"),
        "{names:?}"
    );

    // Between batches: asked at epoch 2's first batch, it stops before the second.
    let out = root.join("batch");
    let mut batches_after = 0;
    let stopped = train(&data, &settings(), &out, &mut |e| {
        if let TrainEvent::Batch(b) = e {
            if interrupt::requested() {
                batches_after += 1;
            }
            if (b.epoch, b.done) == (2, 1) {
                interrupt::request();
            }
        }
    });
    assert!(
        matches!(stopped, Err(LearnError::Interrupted)),
        "{stopped:?}"
    );
    assert_eq!(batches_after, 0, "no batch ran after the request");
    interrupt::clear();
    assert!(!out.join("config.json").exists());
    let resumed = train(&data, &settings(), &out, &mut |_| {}).unwrap();
    assert_eq!(resumed.run, TrainRun::Resumed);
    assert_eq!(files(&out), expected);

    // After the last epoch's writes: the autoregressive validation pass and the card
    // are the end of training, and the request stops it before the card is written.
    let out = root.join("end");
    let stopped = train_with_hook(
        &data,
        &settings(),
        &out,
        &mut |_| {},
        &mut |epoch, point| {
            if (epoch, point) == (3, WritePoint::History) {
                interrupt::request();
            }
        },
    );
    assert!(
        matches!(stopped, Err(LearnError::Interrupted)),
        "{stopped:?}"
    );
    interrupt::clear();
    assert!(
        !out.join("config.json").exists(),
        "the card waits for the whole run"
    );
    let resumed = train(&data, &settings(), &out, &mut |_| {}).unwrap();
    assert_eq!(resumed.run, TrainRun::Resumed);
    assert_eq!(files(&out), expected);
}

#[test]
fn the_autoregressive_decoding_stops_between_steps() {
    // Asks nothing of the process-wide request: safe beside the other test.
    let config = TransformerConfig {
        feature_dim: 4,
        history: 3,
        horizon: 6,
        control_dim: 2,
        d_model: 16,
        heads: 2,
        encoder_layers: 1,
        decoder_layers: 1,
        feed_forward: 32,
        dropout: 0.0,
        architecture: Architecture::Transformer,
    };
    let varmap = VarMap::new();
    let model = Transformer::new(
        &config,
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let src = Tensor::ones((5, 3, 4), DType::F32, &Device::Cpu).unwrap();
    let asked = std::cell::Cell::new(0);
    let stopped = model
        .predict_unless(&src, &|| {
            asked.set(asked.get() + 1);
            asked.get() > 2
        })
        .unwrap();
    assert!(stopped.is_none());
    assert_eq!(
        asked.get(),
        3,
        "asked before each step, stopped at the third"
    );
    let whole = model.predict_unless(&src, &|| false).unwrap().unwrap();
    assert_eq!(
        whole.to_vec3::<f32>().unwrap(),
        model.predict(&src).unwrap().to_vec3::<f32>().unwrap()
    );
}
