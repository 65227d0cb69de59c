// The transformer and its training: shapes, the causal mask, save/load, learning,
// resumption, and damaged model folders.

use std::path::Path;

use crate::scratch;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use tmppi::{ControlBounds, MppiConfig, WarmStart};
use tmppi_learn::dataset::{Dataset, Examples, FORMAT_VERSION, Manifest, ShardEntry, write_shard};
use tmppi_learn::infer::Predictor;
use tmppi_learn::model::{Architecture, Transformer, TransformerConfig, huber_loss, shift_right};
use tmppi_learn::train::{
    EpochReport, TrainEvent, TrainRun, TrainSettings, TrainedModel, WritePoint, train,
    train_with_hook,
};
use tmppi_learn::warm_start::{LearnedWarmStart, Proposal};

fn small_config() -> TransformerConfig {
    TransformerConfig {
        architecture: Default::default(),
        d_model: 16,
        heads: 2,
        encoder_layers: 1,
        decoder_layers: 2,
        feed_forward: 32,
        dropout: 0.1,
        feature_dim: 5,
        history: 3,
        horizon: 4,
        control_dim: 2,
    }
}

fn random(shape: (usize, usize, usize), seed: u64) -> Tensor {
    let mut s = tmppi::noise::Stream::new(seed);
    let n = shape.0 * shape.1 * shape.2;
    let v: Vec<f32> = (0..n).map(|_| s.uniform(0.0, 1.0) as f32).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn fresh_model(config: &TransformerConfig) -> (VarMap, Transformer) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = Transformer::new(config, vb).unwrap();
    (varmap, model)
}

#[test]
fn shapes_and_parameter_count() {
    let config = small_config();
    let (varmap, model) = fresh_model(&config);
    let src = random((3, 3, 5), 1);
    let tgt = random((3, 4, 2), 2);
    let out = model.forward(&src, &tgt, &mut None).unwrap();
    assert_eq!(out.dims(), &[3, 4, 2]);
    assert_eq!(model.predict(&src).unwrap().dims(), &[3, 4, 2]);
    let counted: usize = varmap.all_vars().iter().map(|v| v.elem_count()).sum();
    assert_eq!(counted, config.parameters());
    assert_eq!(shift_right(&tgt).unwrap().dims(), &[3, 4, 2]);
    let shifted = shift_right(&tgt).unwrap().to_vec3::<f32>().unwrap();
    let original = tgt.to_vec3::<f32>().unwrap();
    assert_eq!(shifted[1][0], vec![0.0, 0.0]);
    assert_eq!(shifted[1][2], original[1][1]);
}

#[test]
fn a_later_decoder_input_never_changes_an_earlier_output() {
    let (_, model) = fresh_model(&small_config());
    let src = random((1, 3, 5), 3);
    let tgt = random((1, 4, 2), 4);
    let base = model
        .forward(&src, &tgt, &mut None)
        .unwrap()
        .to_vec3::<f32>()
        .unwrap();
    for changed in 1..4 {
        let mut values = tgt.to_vec3::<f32>().unwrap();
        values[0][changed] = vec![5.0, -3.0];
        let flat: Vec<f32> = values.concat().concat();
        let other = Tensor::from_vec(flat, (1, 4, 2), &Device::Cpu).unwrap();
        let out = model
            .forward(&src, &other, &mut None)
            .unwrap()
            .to_vec3::<f32>()
            .unwrap();
        for t in 0..changed {
            assert_eq!(
                out[0][t], base[0][t],
                "output {t} changed with input {changed}"
            );
        }
        assert_ne!(
            out[0][changed], base[0][changed],
            "input {changed} must matter"
        );
    }
}

#[test]
fn oversized_models_and_zero_patience_are_refused() {
    let huge = TransformerConfig {
        d_model: 100_000_000,
        ..small_config()
    };
    let err = huge.validate().unwrap_err().to_string();
    assert!(
        err.contains("model.d_model") && err.contains("at most"),
        "{err}"
    );
    // Within the size caps but beyond the machine's memory: the estimate names it.
    let large = TransformerConfig {
        d_model: 1 << 20,
        heads: 1,
        feed_forward: 1 << 20,
        ..small_config()
    };
    let err = large.validate().unwrap_err().to_string();
    assert!(err.contains("GiB to train"), "{err}");
    let settings = TrainSettings {
        patience: 0,
        ..TrainSettings::default()
    };
    let err = settings.validate().unwrap_err().to_string();
    assert!(err.contains("train.patience"), "{err}");
    let settings = TrainSettings {
        huber_delta: -0.5,
        ..TrainSettings::default()
    };
    let err = settings.validate().unwrap_err().to_string();
    assert!(err.contains("train.huber_delta"), "{err}");
}

#[test]
fn huber_loss_by_hand() {
    let p = Tensor::from_vec(vec![0.0f32, 0.5, 3.0, -2.0], (1, 2, 2), &Device::Cpu).unwrap();
    let t = Tensor::zeros((1, 2, 2), DType::F32, &Device::Cpu).unwrap();
    let loss = |delta| {
        huber_loss(&p, &t, delta)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    };
    // δ = 1: 0, 0.125, 2.5, 1.5 → mean 1.03125.
    assert!((loss(1.0) - 1.03125).abs() < 1e-6);
    // δ = 0.25: 0, 0.5 − 0.125, 3 − 0.125, 2 − 0.125 → mean 1.28125.
    assert!((loss(0.25) - 1.28125).abs() < 1e-6);
    // δ = 0 is L1: mean |e| = 1.375.
    assert!((loss(0.0) - 1.375).abs() < 1e-6);
}

/// The `labels` of a model folder's card.
fn whole_card_labels(dir: &Path) -> String {
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    card["labels"].as_str().unwrap().to_string()
}

/// A fixed synthetic dataset with a learnable map: 20 "maps" of 60 examples, k = 3
/// feature vectors of F = 5, plans of H = 6 steps × m = 2 that are smooth functions of
/// the newest feature vector.
fn tiny_dataset(dir: &Path) -> Dataset {
    let (k, f, h, m) = (3, 5, 6, 2);
    std::fs::create_dir_all(dir).unwrap();
    let seeds: Vec<u64> = (0..20).collect();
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
    let mut rng = tmppi::noise::Stream::new(42);
    for shard in 0..2 {
        let mut ex = Examples::default();
        for &seed in &seeds[shard * 10..(shard + 1) * 10] {
            for step in 0..60 {
                let newest: Vec<f32> = (0..f).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
                for _ in 0..k {
                    ex.features.extend_from_slice(&newest);
                }
                for t in 0..h {
                    let t = t as f32;
                    ex.plans
                        .push((newest[0] + 0.2 * t).tanh() + 0.5 * newest[3]);
                    ex.plans.push(newest[1] * newest[2] - 0.1 * t * newest[4]);
                }
                ex.map_seed.push(seed as i64);
                ex.step.push(step);
            }
        }
        let file = Manifest::shard_file(shard);
        let sha256 = write_shard(&dir.join(&file), &ex, &manifest).unwrap();
        manifest.shards.push(ShardEntry {
            index: shard,
            file,
            map_seeds: seeds[shard * 10..(shard + 1) * 10].to_vec(),
            examples: ex.len(),
            successes: 0,
            sha256,
            teacher: None,
        });
    }
    Dataset::finish(dir, manifest).unwrap();
    Dataset::open(dir).unwrap()
}

fn tiny_settings(epochs: usize) -> TrainSettings {
    TrainSettings {
        architecture: Architecture::Transformer,
        d_model: 32,
        heads: 4,
        encoder_layers: 1,
        decoder_layers: 1,
        feed_forward: 64,
        dropout: 0.0,
        batch_size: 64,
        learning_rate: 2e-3,
        epochs,
        patience: 100,
        seed: 5,
        huber_delta: 1.0,
    }
}

#[test]
fn training_learns_resumes_and_round_trips() {
    let root = scratch("train");
    let data = tiny_dataset(&root.join("data"));

    // Learning: after 30 epochs the validation loss is below 0.3 × that of predicting the
    // training mean (measured: 0.0098 against 0.0417, a factor of 4.3).
    let out = root.join("model");
    let mut seen = Vec::new();
    let mut batches = 0;
    let outcome = train(
        &data,
        &tiny_settings(30),
        &out,
        &mut |e: TrainEvent| match e {
            TrainEvent::Epoch(r) => seen.push(*r),
            TrainEvent::Batch(b) => {
                assert!(b.done <= b.batches && b.examples_per_second > 0.0);
                batches += 1;
            }
        },
    )
    .unwrap();
    assert_eq!(seen.len(), 30);
    // 1080 training examples in batches of 64: 17 a epoch, each reported.
    assert_eq!(batches, 30 * 17);
    let card = &outcome.card;
    assert!(
        card.best_validation_loss < 0.3 * card.mean_baseline_loss,
        "validation {} vs mean baseline {}",
        card.best_validation_loss,
        card.mean_baseline_loss
    );
    assert!(seen[29].train_loss < 0.5 * seen[0].train_loss);
    let history = std::fs::read_to_string(out.join("history.csv")).unwrap();
    assert_eq!(history.lines().count(), 31);

    // Save/load: the loaded model gives bit-identical predictions, twice.
    let a = TrainedModel::load(&out).unwrap();
    let b = TrainedModel::load(&out).unwrap();
    let src = random((2, 3, 5), 9);
    let pa = a.network.predict(&src).unwrap().to_vec3::<f32>().unwrap();
    let pb = b.network.predict(&src).unwrap().to_vec3::<f32>().unwrap();
    assert_eq!(pa, pb);
    a.check_fits("synthetic", 5, 2, 6).unwrap();
    let err = a.check_fits("racing", 134, 2, 25).unwrap_err().to_string();
    assert!(err.contains("task") && err.contains("racing"), "{err}");
    let err = a.check_fits("synthetic", 5, 2, 20).unwrap_err().to_string();
    assert!(err.contains("horizon") && err.contains("20"), "{err}");
    // An input model: the hint names other models, never another output folder.
    assert!(
        err.contains("give a model trained with horizon 20") && !err.contains("output folder"),
        "{err}"
    );

    // The warm start: history → normalise → predict → inverse → clamp, as by hand.
    let bounds = ControlBounds::new(&[(-0.2, 0.9), (-0.5, 0.3)]);
    let mut warm = LearnedWarmStart::new(&a, bounds.clone(), Proposal::Replace).unwrap();
    let features = [0.3, -0.2, 0.5, 0.1, -0.7];
    warm.observe(&features);
    let mut mean = vec![0.0; 12];
    warm.propose(&[], &[0.0; 12], 2, &mut mean);
    assert!(bounds.contains(&mean) && mean.iter().all(|v| v.is_finite()));
    let mut source: Vec<f32> = features.repeat(3);
    for row in source.chunks_exact_mut(5) {
        a.normalisers.features.transform(row);
    }
    let mut expected = vec![0.0; 12];
    Predictor::new(&a.network)
        .unwrap()
        .predict(&source, &mut expected);
    for u in expected.chunks_exact_mut(2) {
        a.normalisers.controls.inverse(u);
    }
    bounds.clamp(&mut expected);
    assert_eq!(mean, expected);
    assert!(warm.candidates().is_empty());
    assert!(LearnedWarmStart::new(&a, ControlBounds::unbounded(3), Proposal::Replace).is_err());

    // As a candidate: the mean is the previous plan; the candidates are that plan shifted
    // and the same learned plan.
    let mut warm = LearnedWarmStart::new(&a, bounds.clone(), Proposal::Candidate).unwrap();
    warm.observe(&features);
    let previous: Vec<f32> = (0..12).map(|i| i as f32 * 0.01).collect();
    warm.propose(&[], &previous, 2, &mut mean);
    assert_eq!(mean, previous);
    assert_eq!(warm.max_candidates(), 2);
    let (shifted, learned) = warm.candidates().split_at(12);
    assert_eq!(&shifted[..10], &previous[2..]);
    assert_eq!(&shifted[10..], &previous[10..]);
    assert_eq!(learned, &expected[..]);

    // Resumption: a run killed after any write of an epoch's write sequence (epoch 2
    // improves, so every point is reached) and run again equals an unbroken one, bit
    // for bit: losses (f64, through the JSON state), weights, and one checkpoint left.
    let whole = root.join("whole");
    let full = train(&data, &tiny_settings(6), &whole, &mut |_| {}).unwrap();
    let losses = |h: &[EpochReport]| {
        h.iter()
            .map(|r| (r.train_loss.to_bits(), r.validation_loss.to_bits()))
            .collect::<Vec<_>>()
    };
    let checkpoints = |dir: &Path| {
        std::fs::read_dir(dir)
            .unwrap()
            .filter(|e| {
                let name = e.as_ref().unwrap().file_name();
                name.to_string_lossy().starts_with("checkpoint")
            })
            .count()
    };
    let broken = root.join("broken");
    for point in [
        WritePoint::BestWeights,
        WritePoint::Checkpoint,
        WritePoint::State,
        WritePoint::OldCheckpointRemoved,
        WritePoint::History,
    ] {
        let _ = std::fs::remove_dir_all(&broken);
        let killed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let mut hook = |epoch: usize, at: WritePoint| {
                if (epoch, at) == (2, point) {
                    panic!("killed");
                }
            };
            let _ = train_with_hook(&data, &tiny_settings(6), &broken, &mut |_| {}, &mut hook);
        }));
        assert!(killed.is_err(), "{point:?} was never reached");
        let resumed = train(&data, &tiny_settings(6), &broken, &mut |_| {}).unwrap();
        assert_eq!(resumed.run, TrainRun::Resumed, "{point:?}");
        assert_eq!(losses(&resumed.history), losses(&full.history), "{point:?}");
        assert_eq!(
            std::fs::read(broken.join("model.safetensors")).unwrap(),
            std::fs::read(whole.join("model.safetensors")).unwrap(),
            "{point:?}"
        );
        assert_eq!(checkpoints(&broken), 1, "{point:?}");
    }
    // Other settings for the same folder are refused.
    let err = train(&data, &tiny_settings(7), &broken, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("config.json") && err.contains("`training.epochs` is 6 on disk but 7"),
        "{err}"
    );

    // A finished model is never trained over: the same request is verified and done,
    // another one (even with its state and checkpoints gone) is refused, damaged
    // weights are named.
    assert_eq!(whole_card_labels(&whole), "study");
    for entry in std::fs::read_dir(&whole).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("checkpoint-") || name == "train_state.json" {
            std::fs::remove_file(path).unwrap();
        }
    }
    let config_before = std::fs::read(whole.join("config.json")).unwrap();
    let again = train(&data, &tiny_settings(6), &whole, &mut |_| {}).unwrap();
    assert_eq!(again.run, TrainRun::AlreadyDone);
    assert_eq!(losses(&again.history), losses(&full.history));
    let err = train(&data, &tiny_settings(9), &whole, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("config.json") && err.contains("`training.epochs` is 6 on disk but 9"),
        "{err}"
    );
    let mut racing = data.clone();
    racing.manifest.task = "racing".into();
    let err = train(&racing, &tiny_settings(6), &whole, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`task` is synthetic on disk but racing"),
        "{err}"
    );
    let weights = whole.join("model.safetensors");
    let good = std::fs::read(&weights).unwrap();
    let mut bad = good.clone();
    *bad.last_mut().unwrap() ^= 1;
    std::fs::write(&weights, &bad).unwrap();
    let err = train(&data, &tiny_settings(6), &whole, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("SHA-256"),
        "{err}"
    );
    std::fs::write(&weights, &good).unwrap();
    assert_eq!(
        std::fs::read(whole.join("config.json")).unwrap(),
        config_before
    );
    let history = whole.join("history.csv");
    let text = std::fs::read_to_string(&history).unwrap();
    std::fs::write(&history, text.replacen('1', "7", 1)).unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(
        err.contains("history.csv") && err.contains("SHA-256"),
        "{err}"
    );
    std::fs::write(&history, text).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // Written with the default mode (0644 under the usual umask), not 0600.
        let mode = std::fs::metadata(&weights).unwrap().permissions().mode();
        assert_ne!(mode & 0o044, 0, "model.safetensors has mode {mode:o}");
    }

    // Damaged model folders.
    let weights = whole.join("model.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() - 100]).unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(err.contains("model.safetensors"), "{err}");
    // A flipped byte inside a weight: the file still parses, the checksum catches it.
    let mut flipped = bytes.clone();
    let last = flipped.len() - 3;
    flipped[last] ^= 0x10;
    std::fs::write(&weights, &flipped).unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("SHA-256"),
        "{err}"
    );
    std::fs::write(&weights, &bytes).unwrap();
    let normaliser = whole.join("normaliser.json");
    let text = std::fs::read_to_string(&normaliser).unwrap();
    std::fs::write(&normaliser, text.replacen('1', "2", 1)).unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(
        err.contains("normaliser.json") && err.contains("SHA-256"),
        "{err}"
    );
    std::fs::write(&normaliser, text).unwrap();
    TrainedModel::load(&whole).unwrap();
    let config = whole.join("config.json");
    let text = std::fs::read_to_string(&config).unwrap();
    // Issue 38: the card's metadata is covered by its checksum; an edited
    // `epochs_run` or `best_validation_loss` is not believed.
    let card: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (field, value) in [
        ("epochs_run", serde_json::json!(1000)),
        ("best_validation_loss", serde_json::json!(1e-9)),
        ("best_epoch", serde_json::json!(1)),
    ] {
        let mut edited = card.clone();
        edited[field] = value;
        std::fs::write(&config, serde_json::to_string_pretty(&edited).unwrap()).unwrap();
        let err = TrainedModel::load(&whole).unwrap_err().to_string();
        assert!(
            err.contains("config.json") && err.contains("does not match the SHA-256"),
            "{field}: {err}"
        );
    }
    let edited = text.replace("\"d_model\": 32", "\"d_model\": 48");
    std::fs::write(&config, &edited).unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(
        err.contains("config.json") && err.contains("does not match the SHA-256"),
        "{err}"
    );
    // Sealed again (a deliberate edit), the card is read and the weights do not fit it.
    let value: serde_json::Value = serde_json::from_str(&edited).unwrap();
    std::fs::write(&config, tmppi_learn::record::seal(&value, "card").unwrap()).unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("shape"),
        "{err}"
    );
    std::fs::write(&config, "{}").unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(err.contains("config.json"), "{err}");
    std::fs::remove_file(&config).unwrap();
    let err = TrainedModel::load(&whole).unwrap_err().to_string();
    assert!(err.contains("config.json"), "{err}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn the_one_pass_mlp_learns_and_its_fast_path_matches() {
    let root = scratch("mlp");
    let data = tiny_dataset(&root.join("data"));
    let settings = TrainSettings {
        architecture: Architecture::Mlp,
        d_model: 64,
        encoder_layers: 2,
        dropout: 0.0,
        ..tiny_settings(30)
    };
    let out = root.join("model");
    let outcome = train(&data, &settings, &out, &mut |_| {}).unwrap();
    let card = &outcome.card;
    assert_eq!(card.model.architecture, Architecture::Mlp);
    assert!(
        card.best_validation_loss < 0.5 * card.mean_baseline_loss,
        "validation {} vs mean baseline {}",
        card.best_validation_loss,
        card.mean_baseline_loss
    );
    // One pass: the run-time loss is the teacher-forced one.
    assert_eq!(
        card.autoregressive_validation_loss,
        Some(card.best_validation_loss)
    );
    let model = TrainedModel::load(&out).unwrap();
    let src = random((1, 3, 5), 4);
    let expected = model
        .network
        .predict(&src)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let mut fast = vec![0.0; 12];
    Predictor::new(&model.network).unwrap().predict(
        &src.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        &mut fast,
    );
    for (a, b) in fast.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-5, "{fast:?} vs {expected:?}");
    }
    std::fs::remove_dir_all(&root).unwrap();
}
