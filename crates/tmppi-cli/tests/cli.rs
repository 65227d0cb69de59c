//! End-to-end smoke tests of the `tmppi` binary on tiny settings.

mod common;

use std::path::Path;
use std::process::Command;

use common::{TINY_PROFILE, tmppi};

fn scratch(name: &str) -> std::path::PathBuf {
    common::scratch("cli", name)
}

/// Checks every file of a run folder exists and parses; returns the summary.
fn check_run_folder(out: &Path, state_dim: usize, control_dim: usize) -> serde_json::Value {
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let steps = summary["steps"].as_u64().unwrap() as usize;
    assert!(steps >= 1);
    assert!(summary["cost"].as_f64().unwrap().is_finite());
    let termination = summary["termination"].as_str().unwrap();
    assert!(
        ["success", "collision", "timeout"].contains(&termination),
        "{termination}"
    );
    serde_json::from_str::<serde_json::Value>(
        &std::fs::read_to_string(out.join("config.json")).unwrap(),
    )
    .unwrap();

    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "step");
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(
        rows.len(),
        steps + 1,
        "one row per step and the final state"
    );
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), header.len(), "row {i}");
        assert_eq!(row[0].parse::<usize>().unwrap(), i);
        for cell in &row[1..=state_dim] {
            assert!(cell.parse::<f32>().unwrap().is_finite());
        }
        if i < steps {
            for cell in &row[1 + state_dim..1 + state_dim + control_dim + 2] {
                cell.parse::<f32>().unwrap();
            }
        }
    }
    let obstacles = std::fs::read_to_string(out.join("obstacles.csv")).unwrap();
    assert!(obstacles.starts_with("step,obstacle,x_m,y_m,moving"));
    assert!(obstacles.lines().count() > steps);

    let png = std::fs::read(out.join("picture.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() > 10_000, "the picture is nearly empty");
    let svg = std::fs::read_to_string(out.join("picture.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("driven trajectory"));
    // No temporary file is left behind.
    for entry in std::fs::read_dir(out).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        assert!(!name.contains("tmp"), "left over: {name}");
    }
    summary
}

#[test]
fn run_nav2d_writes_every_file() {
    let out = scratch("nav");
    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "32",
        "--horizon",
        "8",
        "--seed",
        "3",
        "--dynamic",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = check_run_folder(&out, 3, 2);
    assert_eq!(summary["mppi"]["samples"], 32);
    assert_eq!(summary["task_config"]["moving_obstacles"], 4);
    let obstacles = std::fs::read_to_string(out.join("obstacles.csv")).unwrap();
    assert!(
        obstacles.lines().any(|l| l.ends_with(",1")),
        "moving obstacles are marked"
    );
}

#[test]
fn run_a_set_of_seeds_writes_each_episode_and_the_summary() {
    let out = scratch("seeds");
    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "16",
        "--horizon",
        "6",
        "--seeds",
        "2-4,9",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8(o.stdout).unwrap();
    assert!(
        table.contains("| success |") && table.contains("95% Wilson"),
        "{table}"
    );
    let mut terminations = Vec::new();
    for seed in [2, 3, 4, 9] {
        let summary = check_run_folder(&out.join(format!("seed-{seed}")), 3, 2);
        assert_eq!(summary["seed"], seed);
        terminations.push(summary["termination"].as_str().unwrap().to_string());
    }
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("seed,termination,steps,cost,mean_planning_ms,folder")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(
        rows.iter().map(|r| r[0]).collect::<Vec<_>>(),
        ["2", "3", "4", "9"]
    );
    assert_eq!(rows.iter().map(|r| r[1]).collect::<Vec<_>>(), terminations);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let s = &summary["summary"];
    let count = |name: &str| s[name]["successes"].as_u64().unwrap();
    assert_eq!(
        count("successes") + count("collisions") + count("timeouts"),
        4
    );
    // An episode folder of the set is the set's: `run` refuses to write into it.
    let inside = out.join("seed-3");
    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "16",
        "--horizon",
        "6",
        "--seed",
        "3",
        "--out",
        inside.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("run-set folder"),
        "{err}"
    );
    // The same seed alone gives the same episode as in the set.
    let alone = scratch("seeds-alone");
    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "16",
        "--horizon",
        "6",
        "--seed",
        "3",
        "--out",
        alone.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert_eq!(
        std::fs::read_to_string(alone.join("obstacles.csv")).unwrap(),
        std::fs::read_to_string(out.join("seed-3/obstacles.csv")).unwrap()
    );
}

/// The point-mass task, registered by one line, goes through `run` and `collect` like
/// the study's tasks.
#[test]
fn a_task_registered_by_one_line_runs_and_collects() {
    let out = scratch("point");
    let o = tmppi(&[
        "run",
        "--task",
        "point",
        "--seeds",
        "0-1",
        "--out",
        out.join("run").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let episode = out.join("run/seed-0");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(episode.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["termination"], "success", "{summary}");
    assert!(episode.join("picture.png").exists() && episode.join("trajectory.csv").exists());
    let profile = out.join("point.toml");
    std::fs::write(&profile, TINY_PROFILE.replace("[nav2d.", "[point.")).unwrap();
    let data = out.join("data");
    let o = tmppi(&[
        "collect",
        "--task",
        "point",
        "--profile",
        profile.to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(
        (manifest["task"].as_str(), manifest["feature_dim"].as_u64()),
        (Some("point"), Some(4))
    );
    // What does not apply to it is refused, naming it.
    let o = tmppi(&[
        "run",
        "--task",
        "point",
        "--dynamic",
        "2",
        "--out",
        out.join("x").to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&o.stderr)
            .contains("`moving_obstacles`: does not apply to the task `point`")
    );
}

#[test]
fn bad_seed_sets_are_clear_errors() {
    for (seeds, says) in [
        ("5-2", "runs backwards"),
        ("1,x", "`x` is not a seed"),
        ("1,2,1", "seed 1 is listed twice"),
        ("0-200000", "more than 100000 seeds"),
        ("-1", "is not a seed"),
    ] {
        let o = tmppi(&["run", "--task", "nav2d", &format!("--seeds={seeds}")]);
        assert_eq!(o.status.code(), Some(2), "{seeds}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(says), "{seeds}: {err}");
    }
    let o = tmppi(&["run", "--task", "nav2d", "--seed", "1", "--seeds", "1-2"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn run_racing_on_a_csv_track_writes_every_file() {
    let out = scratch("racing");
    // A circle of radius 20 m as a track file.
    let mut csv = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
    for i in 0..120 {
        let a = i as f64 / 120.0 * std::f64::consts::TAU;
        csv.push_str(&format!("{},{},2.6,2.6\n", 20.0 * a.cos(), 20.0 * a.sin()));
    }
    let track = out.join("circle.csv");
    std::fs::write(&track, csv).unwrap();
    let run_out = out.join("run");
    let o = tmppi(&[
        "run",
        "--task",
        "racing",
        "--samples",
        "64",
        "--horizon",
        "6",
        "--seed",
        "1",
        "--track",
        track.to_str().unwrap(),
        "--out",
        run_out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Raced at the smallest scale at which its 20 m radius fits the lane's 2.9 m, on a
    // map fitted to it, and told so.
    let told = String::from_utf8_lossy(&o.stderr);
    assert!(
        told.contains("scale 0.15 (the smallest") && told.contains("--track-scale overrides"),
        "{told}"
    );
    let summary = check_run_folder(&run_out, 4, 2);
    assert_eq!(summary["track"]["scale_rule"], "fitted");
    let length = summary["track"]["length_m"].as_f64().unwrap();
    assert!(
        (length - 0.15 * 40.0 * std::f64::consts::PI).abs() < 0.1,
        "length {length}"
    );
    // 50 obstacles per 306.5 m, 500 steps per 306.5 m.
    assert_eq!(summary["track"]["obstacles"], 3);
    assert_eq!(summary["track"]["step_budget"], 31);
    // Several tracks take no single scale.
    let o = tmppi(&[
        "run",
        "--task",
        "racing",
        "--track",
        track.to_str().unwrap(),
        "--track",
        track.to_str().unwrap(),
        "--track-scale",
        "1",
        "--out",
        run_out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("track_scale") && err.contains("single track"),
        "{err}"
    );
}

#[test]
fn run_racing_on_the_built_in_track() {
    let out = scratch("builtin");
    let o = tmppi(&[
        "run",
        "--task",
        "racing",
        "--samples",
        "64",
        "--horizon",
        "6",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = check_run_folder(&out, 4, 2);
    assert_eq!(summary["track"]["source"], "built-in");
}

#[test]
fn bad_input_gives_a_clear_error() {
    let out = scratch("errors");
    let o = tmppi(&[
        "run",
        "--task",
        "racing",
        "--track",
        "/no/such/track.csv",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/no/such/track.csv"), "{err}");

    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--dynamic",
        "16",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("moving_obstacles"));

    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("samples"));

    let bad = out.join("bad.csv");
    std::fs::write(
        &bad,
        "x_m,y_m,w_tr_right_m,w_tr_left_m\n1,2,3,4\n5,oops,1,1\n",
    )
    .unwrap();
    let o = tmppi(&[
        "run",
        "--task",
        "racing",
        "--track",
        bad.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(":3") && err.contains("oops"), "{err}");
}

/// Options out of range or for the other task end in a usage error (exit 2) or an
/// error (exit 1) that names the option, and write nothing.
#[test]
fn hostile_options_are_named_errors() {
    let out = scratch("hostile");
    let run_out = out.join("run");
    let out_arg = run_out.to_str().unwrap();
    for (args, code, says) in [
        (
            vec!["run", "--task", "nav2d", "--seed", "-1"],
            2,
            "is not a seed",
        ),
        (
            vec!["run", "--task", "nav2d", "--threads", "0"],
            2,
            "thread count",
        ),
        (
            vec!["run", "--task", "nav2d", "--threads", "100000"],
            2,
            "thread count",
        ),
        (
            vec!["run", "--task", "racing", "--track-scale", "2"],
            2,
            "--track",
        ),
        (
            vec!["run", "--task", "nav2d", "--heading-indicator"],
            1,
            "`heading_indicator`: does not apply to the task `nav2d`",
        ),
        (
            vec![
                "run",
                "--task",
                "nav2d",
                "--samples",
                "10000000",
                "--horizon",
                "100000",
            ],
            1,
            "GiB",
        ),
        (
            vec!["run", "--task", "nav2d", "--samples", "-5"],
            2,
            "`-5` is not a count ≥ 1: it is negative",
        ),
        (
            vec!["run", "--task", "nav2d", "--seed", "18446744073709551616"],
            2,
            "is not a seed: it is too large",
        ),
        (
            vec!["run", "--task", "nav2d", "--snapshots", "3,100000"],
            1,
            "--snapshots 100000",
        ),
        (
            vec!["run", "--task", "nav2d", "--model", "runs/no-such-model"],
            1,
            "--model is given, but the method MPPI does not use it: give --method \
             TransformerMPPI or TransformerMPPI+candidate",
        ),
        (
            vec![
                "run",
                "--task",
                "nav2d",
                "--method",
                "TransformerMPPI",
                "--teacher-model",
                "runs/no-such-model",
            ],
            1,
            "--teacher-model is given, but the method TransformerMPPI does not use it",
        ),
        (vec!["bench", "--steps", "0"], 2, "--steps"),
        (vec!["bench", "--threads", "0"], 2, "thread count"),
    ] {
        let mut all = args.clone();
        if all[0] == "run" {
            all.extend(["--out", out_arg]);
        }
        let o = tmppi(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            !run_out.join("config.json").exists(),
            "{args:?} wrote a config"
        );
    }
}

#[test]
fn collect_then_dataset_info() {
    let out = scratch("collect");
    let data = out.join("data");
    let args = |samples: &str| {
        vec![
            "collect".to_string(),
            "--task".into(),
            "nav2d".into(),
            "--profile".into(),
            "quick".into(),
            "--maps".into(),
            "2".into(),
            "--samples".into(),
            samples.into(),
            "--out".into(),
            data.to_str().unwrap().into(),
        ]
    };
    let run = |a: Vec<String>| {
        Command::new(env!("CARGO_BIN_EXE_tmppi"))
            .args(a)
            .output()
            .unwrap()
    };
    let o = run(args("8"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for file in [
        "manifest.json",
        "shard-00000.safetensors",
        "normaliser.json",
    ] {
        assert!(data.join(file).exists(), "{file} is missing");
    }
    // The same arguments again: nothing to redo, still fine.
    assert!(run(args("8")).status.success());
    // Other arguments for the same folder are refused, naming what differs.
    let o = run(args("9"));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("`mppi.samples` is 8 on disk but 9") && err.contains("another output folder"),
        "{err}"
    );

    let o = tmppi(&["dataset", "info", data.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("× 5 × 33") && text.contains("× 20 × 2"),
        "{text}"
    );
    assert!(text.contains("maps      2"), "{text}");
    let o = tmppi(&["dataset", "info", out.join("nothing").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("manifest.json"));
}

/// Which stages the last `reproduce` into `run_dir` skipped, from its stage_times.json.
fn stages_skipped(run_dir: &Path) -> Vec<bool> {
    let times: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("stage_times.json")).unwrap())
            .unwrap();
    times
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["skipped"].as_bool().unwrap())
        .collect()
}

/// The model folder still loads: its files are as `train` left them.
fn tmppi_learn_loads(model: &Path) {
    let card = std::fs::read_to_string(model.join("config.json")).unwrap();
    assert!(card.contains("\"files\""), "{card}");
    let o = tmppi(&[
        "eval",
        "--task",
        "nav2d",
        "--model",
        model.to_str().unwrap(),
        "--episodes",
        "1",
        "--samples",
        "8",
        "--moving",
        "0",
        "--out",
        model.with_extension("check").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn csv_rows(path: &Path, header: &str) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), header, "{}", path.display());
    let width = header.split(',').count();
    lines
        .map(|l| {
            let row: Vec<String> = l.split(',').map(String::from).collect();
            assert_eq!(row.len(), width, "{}: {l}", path.display());
            row
        })
        .collect()
}

#[test]
fn reproduce_runs_every_stage_and_resumes() {
    let out = scratch("reproduce");
    let profile = out.join("tiny.toml");
    std::fs::write(&profile, TINY_PROFILE).unwrap();
    let run_dir = out.join("run");
    let args = [
        "reproduce",
        "--task",
        "nav2d",
        "--profile",
        profile.to_str().unwrap(),
        "--out",
        run_dir.to_str().unwrap(),
    ];
    let o = tmppi(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let task = run_dir.join("nav2d");
    for f in [
        "data/manifest.json",
        "data/normaliser.json",
        "data-teacher/manifest.json",
        "model-teacher/model.safetensors",
        "data-dagger-1/manifest.json",
        "model-dagger-1/model.safetensors",
        "model/model.safetensors",
        "model/config.json",
        "model/normaliser.json",
        "model/history.csv",
        "model/loss.png",
        "model/loss.svg",
    ] {
        assert!(task.join(f).exists(), "{f} is missing");
    }
    // The DAgger round: the teacher's model drove on new maps, and the last model was
    // trained on both datasets.
    let read = |f: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(task.join(f)).unwrap()).unwrap()
    };
    let (first, round) = (
        read("data-teacher/manifest.json"),
        read("data-dagger-1/manifest.json"),
    );
    assert!(first["driver"].is_null());
    assert!(
        round["driver"]["model"]
            .as_str()
            .unwrap()
            .ends_with("model-teacher")
    );
    assert_eq!(round["driver"]["samples"], 16);
    let seeds = |m: &serde_json::Value| m["map_seeds"].as_array().unwrap().clone();
    assert!(seeds(&round).iter().all(|s| !seeds(&first).contains(s)));
    let card = read("model-dagger-1/config.json");
    assert!(
        card["more_datasets"][0]
            .as_str()
            .unwrap()
            .ends_with("data-dagger-1")
    );
    let eval = task.join("eval");
    let episodes = csv_rows(
        &eval.join("episodes.csv"),
        "seed,episode,method,samples,moving_obstacles,success,collision,steps,cost,inference_ms,mppi_ms,rejected_proposals,planner_samples,seeded_previous,seeded_shifted,seeded_learned",
    );
    // 2 maps × 6 methods × {K 16, K 32, K 16 with 3 moving obstacles}, and the two
    // compute-matched baselines on the 2 maps at K 16.
    assert_eq!(episodes.len(), 40);
    let learned = [
        "TransformerMPPI",
        "TransformerMPPI+candidate",
        "Teacher-TMPPI",
        "Teacher-TMPPI+candidate",
    ];
    for row in &episodes {
        let method = row[2].as_str();
        assert!(
            learned.contains(&method)
                || [
                    "MPPI",
                    "MPPI+shift",
                    "MPPI-compute-matched",
                    "MPPI+shift-compute-matched"
                ]
                .contains(&method),
            "{method}"
        );
        assert!(row[8].parse::<f64>().unwrap().is_finite());
        let inference: f64 = row[9].parse().unwrap();
        assert_eq!(inference > 0.0, learned.contains(&method), "{row:?}");
        // Every step was seeded by exactly one plan; only learned methods by theirs.
        let seeded: Vec<usize> = row[13..16].iter().map(|x| x.parse().unwrap()).collect();
        assert_eq!(
            seeded.iter().sum::<usize>(),
            row[7].parse::<usize>().unwrap()
        );
        if !learned.contains(&method) {
            assert_eq!(seeded[2], 0, "{row:?}");
        }
        let planner: usize = row[12].parse().unwrap();
        assert_eq!(
            planner == row[3].parse::<usize>().unwrap(),
            !method.ends_with("compute-matched"),
            "{row:?}"
        );
    }
    let summary_header = "method,samples,moving_obstacles,episodes,successes,success_rate,success_ci_low,success_ci_high,collisions,mean_cost,cost_ci_half,cost_n,mean_steps,steps_ci_half,inference_ms,mppi_ms,rejected_proposals,learned_share";
    // 6 methods × 2 K, and the two compute-matched baselines at the smallest.
    assert_eq!(
        csv_rows(&eval.join("by_samples.csv"), summary_header).len(),
        14
    );
    assert_eq!(
        csv_rows(&eval.join("by_moving.csv"), summary_header).len(),
        14
    );
    // Each of 5 methods against MPPI in 3 settings (the matched two in 1), cost and steps.
    assert_eq!(
        csv_rows(
            &eval.join("paired.csv"),
            "samples,moving_obstacles,method,quantity,pairs,mean_method,mean_mppi,difference,ci_half,verdict",
        )
        .len(),
        2 * (5 * 3 + 2)
    );
    assert_eq!(
        csv_rows(
            &eval.join("per_episode.csv"),
            "episode,method,success,steps,cost"
        )
        .len(),
        16
    );
    assert_eq!(
        csv_rows(
            &eval.join("predicted_vs_mppi.csv"),
            "horizon_step,control,predicted,mppi"
        )
        .len(),
        40
    );
    assert!(csv_rows(&eval.join("trajectories.csv"), "method,step,x_m,y_m").len() > 2);
    let report = std::fs::read_to_string(eval.join("report.md")).unwrap();
    assert!(report.contains("Against the number of samples") && report.contains("Paired"));
    let images: Vec<&str> = report
        .split("](")
        .skip(1)
        .map(|s| s.split(')').next().unwrap())
        .collect();
    assert_eq!(images.len(), 12);
    // The cost–time front: every method at both K (one thread, timed), and the two
    // matched baselines at their own K.
    let front = csv_rows(
        &eval.join("front.csv"),
        "method,samples,ms_per_step,fastest_round_ms,slowest_round_ms,episodes,successes,mean_cost,cost_ci_half",
    );
    assert_eq!(front.len(), 6 * 2 + 2);
    // Each time is the median of its rounds, within their spread.
    for r in &front {
        let [ms, fastest, slowest] = [2, 3, 4].map(|i| r[i].parse::<f64>().unwrap());
        assert!(0.0 < fastest && fastest <= ms && ms <= slowest, "{r:?}");
    }
    assert!(report.contains("At equal wall-clock") && report.contains("**Verdict:**"));
    assert!(report.contains("gap closed"));
    // The verdict in numbers says what the report says.
    let verdict: serde_json::Value =
        serde_json::from_slice(&std::fs::read(eval.join("verdict.json")).unwrap()).unwrap();
    let v = &verdict["verdict"];
    let pays = v["pays_for_itself"].as_bool().unwrap();
    assert_eq!(report.contains("**it pays for itself"), pays, "{v}");
    let baseline = v["baseline"].as_str().unwrap();
    assert!(
        report.contains(&format!("against the better baseline, `{baseline}`")),
        "{v}"
    );
    let learned = &v["learned"];
    assert!(report.contains(&format!(
        "has {}/{} successes",
        learned["successes"], learned["n"]
    )));
    assert!(verdict["compute_match"]["mppi"]["fits"].is_boolean());
    for image in images {
        let png = std::fs::read(eval.join(image)).unwrap_or_else(|_| panic!("{image} is missing"));
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{image}");
        assert!(
            eval.join(image).with_extension("svg").exists(),
            "{image} has no SVG"
        );
    }
    assert!(run_dir.join("report.md").exists());

    // Run again: every stage is kept.
    let o = tmppi(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(stages_skipped(&run_dir), [true; 7]);

    // An edited profile makes every stage stale from the first changed one on: the old
    // folders are moved aside, not deleted, and the stages run again.
    std::fs::write(&profile, TINY_PROFILE.replacen("maps = 3", "maps = 4", 1)).unwrap();
    let o = tmppi(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("collect") && err.contains("moved to"), "{err}");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(task.join("data/manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["map_seeds"].as_array().unwrap().len(), 4);
    assert!(task.join("data.old/manifest.json").exists());
    assert!(task.join("model.old/config.json").exists());
    assert!(task.join("eval.old/report.md").exists());
    // Only the eval settings changed: collect and train are kept.
    std::fs::write(
        &profile,
        TINY_PROFILE.replacen("maps = 3", "maps = 4", 1).replacen(
            "episodes = 2",
            "episodes = 1",
            1,
        ),
    )
    .unwrap();
    let o = tmppi(&args);
    assert!(o.status.success());
    assert_eq!(
        stages_skipped(&run_dir),
        [true, true, true, true, true, true, false]
    );

    // Commands never write into each other's folders.
    for (command, more) in [
        (
            "run",
            vec!["--task", "nav2d", "--samples", "8", "--horizon", "4"],
        ),
        (
            "collect",
            vec!["--task", "nav2d", "--profile", profile.to_str().unwrap()],
        ),
    ] {
        let mut all = vec![command];
        all.extend(more);
        let model = task.join("model");
        all.extend(["--out", model.to_str().unwrap()]);
        let o = tmppi(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{command}");
        assert!(
            err.contains("is a model folder (`tmppi train`)"),
            "{command}: {err}"
        );
    }
    tmppi_learn_loads(&task.join("model"));

    // A model for another task is refused with a clear message.
    let o = tmppi(&[
        "eval",
        "--task",
        "racing",
        "--model",
        task.join("model").to_str().unwrap(),
        "--out",
        out.join("e").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("a model of the task `nav2d`, not of the task `racing`"),
        "{err}"
    );
}

#[test]
fn bench_times_a_registered_task_and_the_user_problem_as_json_rows() {
    for (task, problem, threads, rows) in [("point", "point", "1,2", 2), ("user", "user", "1", 4)] {
        let o = tmppi(&[
            "bench",
            "--task",
            task,
            "--steps",
            "1",
            "--threads",
            threads,
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let planning = json["planning"].as_array().unwrap();
        assert_eq!(planning.len(), rows, "{json}");
        for row in planning {
            assert_eq!(row["problem"], problem);
            assert!(row["ns_per_sample_step"].as_f64().unwrap() > 0.0);
            assert!(row["after_pause_ms"].as_f64().unwrap() > 0.0);
            assert!(["avx512", "avx2", "baseline"].contains(&row["vector_unit"].as_str().unwrap()));
            // The one-thread run against itself, round by round, is exactly 1.
            let speedup = row["paired_speedup"].as_f64().unwrap();
            match row["threads"].as_u64().unwrap() {
                1 => assert_eq!(speedup, 1.0),
                2 => assert!(speedup.is_finite() && speedup > 0.0, "{row}"),
                t => panic!("a row of {t} threads"),
            }
        }
        // With two threads among the counts, the round trip between two spinning threads
        // before and after the timings (null where it could not be timed: one CPU, or
        // too few round trips done in 0.2 s on a busy machine; the function itself is
        // tested in bench.rs); with one, none.
        let trips = &json["cross_cpu_round_trip_ns"];
        if threads == "1" {
            assert!(trips.is_null(), "{json}");
        } else {
            for when in ["before", "after"] {
                let ns = trips.get(when).unwrap_or_else(|| panic!("{json}"));
                assert!(
                    ns.is_null() || ns.as_f64().is_some_and(|ns| ns > 0.0 && ns < 1e7),
                    "{when}: {ns}"
                );
            }
        }
    }
    // A narrower vector unit is used when asked for; an unknown one is refused.
    let o = tmppi(&[
        "bench",
        "--task",
        "point",
        "--steps",
        "1",
        "--threads",
        "1",
        "--json",
        "--vector-unit",
        "baseline",
    ]);
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(json["planning"][0]["vector_unit"], "baseline");
    let o = tmppi(&["bench", "--vector-unit", "avx1024"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("avx512, avx2 or baseline"));
    let o = tmppi(&["bench", "--task", "boat"]);
    assert!(!o.status.success());
}

/// Issue 38, "`--first-seed` at the edges": 2^64 − 1 with two episodes was reported as
/// overlapping the training maps (it is an overflow), and `--first-seed -1` gave clap's
/// "unexpected argument". Both are named, before any model is read or folder written.
#[test]
fn first_seed_at_the_edges_overflow_and_negatives_are_named() {
    let out = scratch("first-seed-edges").join("eval");
    let eval = |more: &[&str]| {
        let mut args = vec!["eval", "--task", "nav2d", "--model", "/no/such/model"];
        args.extend(["--out", out.to_str().unwrap()]);
        args.extend(more);
        tmppi(&args)
    };
    let o = eval(&["--first-seed", "18446744073709551615", "--episodes", "2"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("eval.first_seed")
            && err.contains("18446744073709551615 with 2 episodes overflows")
            && err.contains("must fit in u64")
            && err.contains("at most 18446744073709551614")
            && !err.contains("training maps"),
        "{err}"
    );
    // One episode at 2^64 − 1 fits: the next error is the missing model.
    let o = eval(&["--first-seed", "18446744073709551615", "--episodes", "1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("/no/such/model") && !err.contains("overflows"),
        "{err}"
    );
    for (seed, says) in [
        ("-1", "`-1` is not a seed: it is negative"),
        ("-18446744073709551616", "it is negative"),
        ("18446744073709551616", "it is too large"),
        ("1e6", "not a whole number"),
    ] {
        let o = eval(&["--first-seed", seed]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{seed}: {err}");
        assert!(
            err.contains("--first-seed") && err.contains(says) && !err.contains("unexpected"),
            "{seed}: {err}"
        );
    }
    assert!(!out.exists());
}

/// Issue 38, "`--seeds -1-3` reaches clap": a negative seed in a set is named by
/// `--seeds`' own parser, whichever way it is written.
#[test]
fn negative_seed_ranges_are_named_not_left_to_clap() {
    let out = scratch("negative-seeds").join("run");
    for (seeds, says) in [
        (
            "-1-3",
            "`-1` is not a seed: it is negative (from 0 to 2^64 - 1), in `-1-3`",
        ),
        ("-1", "`-1` is not a seed: it is negative"),
        ("3--1", "`-1` is not a seed: it is negative"),
        ("0,-2", "`-2` is not a seed: it is negative"),
        ("-x-3", "`-x` is not a seed"),
    ] {
        let o = tmppi(&[
            "run",
            "--task",
            "nav2d",
            "--seeds",
            seeds,
            "--out",
            out.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{seeds}: {err}");
        assert!(
            err.contains("--seeds") && err.contains(says) && !err.contains("unexpected"),
            "{seeds}: {err}"
        );
    }
    assert!(!out.exists());
}

/// Issue 38, "`--samples 10000000` accepted, with 2.7 GB and no progress line when
/// stderr is not a terminal": K is checked against the available memory before any
/// work (an error naming --samples, the memory it needs and the largest K that fits;
/// a set counts the planners that run at once), and where stderr is not a terminal
/// (here, a pipe) the progress is plain lines.
#[test]
fn huge_samples_are_refused_before_any_work_and_progress_is_plain_lines_off_a_terminal() {
    let root = scratch("huge-samples");
    let out = root.join("run");
    for more in [&[][..], &["--seeds", "0-3", "--threads", "2"][..]] {
        let mut args = vec!["run", "--task", "nav2d", "--samples", "2000000000"];
        args.extend(["--horizon", "1000", "--out", out.to_str().unwrap()]);
        args.extend(more);
        let o = tmppi(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(
            err.contains("--samples 2000000000: K = 2000000000 with H = 1000 needs")
                && err.contains("GiB of planning buffers")
                && err.contains("GiB available; give --samples "),
            "{err}"
        );
        if !more.is_empty() {
            assert!(
                err.contains("for the 2 episodes planning at once")
                    && err.contains("or fewer --threads"),
                "{err}"
            );
        }
        assert!(!out.exists(), "{err}");
    }
    // The largest K it names fits.
    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "2000000000",
        "--horizon",
        "1000",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    let fits: u64 = err
        .split("give --samples ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|k| k.parse().ok())
        .unwrap_or_else(|| panic!("{err}"));
    assert!(fits < 2_000_000_000, "{err}");
    // Plain progress lines: the steps of an episode, the episodes of a set.
    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "8",
        "--horizon",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.lines()
            .any(|l| l.starts_with("nav2d seed 0: 1/") && l.contains(" steps, ")),
        "{err}"
    );
    let set = root.join("set");
    let o = tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "8",
        "--horizon",
        "4",
        "--seeds",
        "0-1",
        "--out",
        set.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("nav2d: 1/2 episodes, "), "{err}");
}

/// Issue 38, "a profile name used as a path": `name = "../../escaped"` sent the
/// default output folder outside `runs/`. The name is checked when the profile is
/// read, by every command, naming the file and the field.
#[test]
fn a_profile_name_used_as_a_path_is_refused_naming_the_file_and_field() {
    let root = scratch("profile-name");
    let work = root.join("work");
    std::fs::create_dir_all(&work).unwrap();
    let profile = root.join("escape.toml");
    std::fs::write(
        &profile,
        TINY_PROFILE.replacen("name = \"tiny\"", "name = \"../../escaped\"", 1),
    )
    .unwrap();
    let p = profile.to_str().unwrap();
    for args in [
        vec!["collect", "--task", "nav2d", "--profile", p],
        vec!["train", "--data", "nowhere", "--profile", p],
        vec![
            "eval",
            "--task",
            "nav2d",
            "--model",
            "nowhere",
            "--profile",
            p,
        ],
        vec!["reproduce", "--task", "nav2d", "--profile", p],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_tmppi"))
            .args(&args)
            .current_dir(&work)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains(&format!(
                "{p}: line 3: invalid `name`: `../../escaped` is not a plain name"
            )),
            "{args:?}: {err}"
        );
    }
    let made: Vec<_> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(made.len(), 2, "{made:?}");
    assert_eq!(std::fs::read_dir(&work).unwrap().count(), 0);
}

/// Issue 38, "a run-set folder reused with other seeds": the folder kept the earlier
/// set's episode folders beside the new ones. Now the set is made again cleanly: the
/// episode folders of seeds it does not have go (only if they hold nothing but a
/// run's files), and its summaries list its own seeds only.
#[test]
fn a_run_set_folder_reused_with_other_seeds_is_made_again_cleanly() {
    let out = scratch("set-reused").join("set");
    let set = |seeds: &str| {
        tmppi(&[
            "run",
            "--task",
            "nav2d",
            "--samples",
            "8",
            "--horizon",
            "4",
            "--seeds",
            seeds,
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let folders = || {
        let mut names: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| n.starts_with("seed-"))
            .collect();
        names.sort();
        names
    };
    assert!(set("0-2").status.success());
    assert_eq!(folders(), ["seed-0", "seed-1", "seed-2"]);
    let o = set("2,5");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(folders(), ["seed-2", "seed-5"]);
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let seeds: Vec<&str> = csv.lines().skip(1).map(|l| &l[..1]).collect();
    assert_eq!(seeds, ["2", "5"]);
    // The same set again, from a seed-2 folder whose files are another run's: made anew.
    std::fs::write(out.join("seed-2/picture.svg"), "old").unwrap();
    assert!(set("2,5").status.success());
    assert_ne!(
        std::fs::read_to_string(out.join("seed-2/picture.svg")).unwrap(),
        "old"
    );
    // An old episode folder that holds something no run wrote: named, and nothing of
    // it lost.
    std::fs::write(out.join("seed-5/notes.txt"), "mine").unwrap();
    let o = set("7");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("seed-5 is an episode folder of an earlier set with other seeds")
            && err.contains("holds `notes.txt`, which no run wrote"),
        "{err}"
    );
    assert!(out.join("seed-5/.made-by.json").exists());
    assert_eq!(
        std::fs::read_to_string(out.join("seed-5/notes.txt")).unwrap(),
        "mine"
    );
    assert!(!out.join("summary.json").exists());
}

/// Issue 38, "`reproduce --out` a task subfolder is refused for the wrong reason": it
/// was called a folder "not made by this version of tmppi"; it is part of a
/// reproduction, which is named, with the way to resume it.
#[test]
fn reproduce_into_a_task_subfolder_names_the_reproduction_it_is_part_of() {
    let root = scratch("repro-sub");
    let reproduction = root.join("repro");
    std::fs::create_dir_all(reproduction.join("nav2d/data")).unwrap();
    std::fs::write(
        reproduction.join(".made-by.json"),
        "{\"kind\": \"reproduction\"}",
    )
    .unwrap();
    std::fs::write(
        reproduction.join("nav2d/data/.made-by.json"),
        "{\"kind\": \"dataset\"}",
    )
    .unwrap();
    let profile = root.join("tiny.toml");
    std::fs::write(&profile, TINY_PROFILE).unwrap();
    for sub in ["nav2d", "racing"] {
        let folder = reproduction.join(sub);
        let o = tmppi(&[
            "reproduce",
            "--task",
            "nav2d",
            "--profile",
            profile.to_str().unwrap(),
            "--out",
            folder.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(
            err.contains(&format!(
                "is inside {}, a reproduction folder (`tmppi reproduce`)",
                reproduction.display()
            )) && err.contains("to resume that reproduction give its folder")
                && !err.contains("not made by this version"),
            "{err}"
        );
    }
    assert!(!reproduction.join("racing").exists());
}
