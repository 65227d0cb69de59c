//! A task made of programs (`tmppi_envs::program`), defined here, goes through the
//! pipeline through the typed jobs; its programs' checksums follow its files, and a
//! model or a dataset of other programs is refused, naming what changed.

use std::path::Path;

use tmppi::program::{Model, Op, Program};
use tmppi::{ControlBounds, MppiConfig, Real};
use tmppi_cli::jobs::{CollectJob, EvalJob, TrainJob};
use tmppi_envs::EnvError;
use tmppi_envs::program::{ProgramSpec, ProgramTask, Starts};
use tmppi_learn::collect::CollectSettings;
use tmppi_learn::eval::EvalSettings;
use tmppi_learn::model::Architecture;
use tmppi_learn::profile::{Profile, TaskProfile};
use tmppi_learn::train::TrainSettings;

/// x' = x + 0.1 u on a line; the stage cost (x' − g)², g the episode's goal (parameter
/// 0); success within 0.05 of it.
fn line(cost_scale: Real) -> Model {
    use Op::*;
    let dynamics = vec![State(0), Control(0), Const(0.1), MulAdd(1, 2, 0)];
    let stage = vec![
        State(0),
        Param(0),
        Sub(0, 1),
        Mul(2, 2),
        Const(cost_scale),
        Mul(3, 4),
    ];
    let program = |ops, out| Program::new(ops, out, (1, 1, 1)).unwrap();
    Model::new(
        program(dynamics, vec![3]),
        program(stage, vec![5]),
        None,
        ControlBounds::new(&[(-1.0, 1.0)]),
        vec![0.0],
    )
    .unwrap()
}

/// The goal of seed s: 1 + (s mod 5) / 5, from rest at 0.
struct Goals;

impl Starts for Goals {
    fn start(&self, seed: u64) -> Result<(Vec<Real>, Vec<Real>), EnvError> {
        Ok((vec![0.0], vec![1.0 + (seed % 5) as Real / 5.0]))
    }
}

fn task(cost_scale: Real) -> ProgramTask {
    use Op::*;
    let success = vec![State(0), Param(0), Sub(0, 1), Abs(2), Const(0.05), Lt(3, 4)];
    ProgramTask::from_spec(ProgramSpec {
        name: "line".into(),
        model: line(cost_scale),
        success: Some(Program::new(success, vec![5], (1, 0, 1)).unwrap()),
        state_names: vec!["x_m".into()],
        control_names: vec!["v_mps".into()],
        params: vec![("goal".into(), 1)],
        steps: 40,
        mppi: MppiConfig {
            samples: 64,
            horizon: 8,
            noise_sigma: vec![0.5],
            ..MppiConfig::default()
        },
        starts: Box::new(Goals),
    })
    .unwrap()
}

fn tiny_profile() -> Profile {
    let settings = TaskProfile {
        collect: CollectSettings {
            maps: 4,
            samples: 64,
            maps_per_shard: 2,
            ..CollectSettings::default()
        },
        train: TrainSettings {
            architecture: Architecture::Mlp,
            d_model: 16,
            encoder_layers: 1,
            dropout: 0.0,
            batch_size: 32,
            epochs: 2,
            ..TrainSettings::default()
        },
        eval: EvalSettings {
            episodes: 2,
            samples: vec![16],
            moving_obstacles: vec![0],
            ..EvalSettings::default()
        },
        teacher: None,
    };
    Profile {
        name: "tiny".into(),
        tasks: [("line".to_string(), settings)].into(),
    }
}

fn message(e: anyhow::Error) -> String {
    format!("{e:#}")
}

#[test]
fn a_program_task_goes_through_the_pipeline_and_other_programs_are_refused() {
    let dir = std::env::temp_dir().join(format!("tmppi-program-task-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let profile = tiny_profile();
    let collect = |task: ProgramTask, out: &Path| {
        CollectJob {
            out: Some(out.to_path_buf()),
            ..CollectJob::default()
        }
        .run_task(task, &profile)
    };
    let data = collect(task(1.0), &dir.join("data")).unwrap();
    let manifest = tmppi_learn::dataset::Dataset::open(&data).unwrap().manifest;
    assert_eq!(manifest.task, "line");
    assert!(manifest.task_config["programs_sha256"]["stage"].is_string());
    let model = TrainJob {
        data: vec![data.clone()],
        out: Some(dir.join("model")),
        ..TrainJob::default()
    }
    .run_with(&profile)
    .unwrap();
    let card = tmppi_learn::train::TrainedModel::load(&model).unwrap().card;
    assert_eq!(
        card.task_programs,
        Some(manifest.task_config["programs_sha256"].clone())
    );
    let eval = |task: ProgramTask, out: &str| {
        EvalJob {
            model: model.clone(),
            out: Some(dir.join(out)),
            ..EvalJob::default()
        }
        .run_task(task, &profile)
    };
    let evaluation = eval(task(1.0), "eval").unwrap();
    let report = std::fs::read_to_string(evaluation.join("report.md")).unwrap();
    assert!(report.contains("TransformerMPPI+candidate"), "{report}");

    // Another stage cost: the model is refused, naming the program that changed; the
    // dataset's folder refuses to be resumed with it.
    let refused = message(eval(task(2.0), "eval-other").unwrap_err());
    assert!(
        refused.contains("programs of `line`") && refused.contains("stage"),
        "{refused}"
    );
    let refused = message(collect(task(2.0), &data).unwrap_err());
    assert!(refused.contains("programs_sha256.stage"), "{refused}");
    std::fs::remove_dir_all(&dir).unwrap();
}
