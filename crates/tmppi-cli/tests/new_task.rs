//! A task defined outside the crates, registered nowhere, goes through the whole
//! pipeline through the typed jobs: the example `new_task` itself, run here.

#[path = "../examples/new_task.rs"]
#[allow(dead_code)]
mod example;

#[test]
fn a_task_of_ones_own_is_collected_trained_evaluated_and_run() {
    let dir = std::env::temp_dir().join(format!("tmppi-new-task-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let made = example::pipeline(&dir).expect("the pipeline runs");

    let data = tmppi_learn::dataset::Dataset::open(&made.data).unwrap();
    assert_eq!(data.manifest.task, "park");
    assert!(data.manifest.complete && data.manifest.examples() > 0);

    let model = tmppi_learn::train::TrainedModel::load(&made.model).unwrap();
    assert_eq!(model.card.task, "park");

    let report = std::fs::read_to_string(made.evaluation.join("report.md")).unwrap();
    for method in [
        "MPPI",
        "TransformerMPPI+candidate",
        "MPPI+shift-compute-matched",
    ] {
        assert!(report.contains(method), "the report has {method}");
    }
    let episodes = std::fs::read_to_string(made.evaluation.join("episodes.csv")).unwrap();
    assert!(episodes.lines().count() > 1);

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(made.episode.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["method"], "TransformerMPPI+candidate", "{summary}");
    assert!(made.episode.join("trajectory.csv").is_file());

    // A second call finds every stage finished and verifies it.
    let again = example::pipeline(&dir).expect("the finished stages verify");
    assert_eq!(again.evaluation, made.evaluation);
    std::fs::remove_dir_all(&dir).unwrap();
}
