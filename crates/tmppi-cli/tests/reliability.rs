//! Nothing lost, nothing silently wrong (issue 20): killed runs restart at once, finished
//! folders are verified and never rewritten, models keep their roles, and every input is
//! checked before anything is written. Each test names the case it pins.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::{TINY_PROFILE as PROFILE, tmppi};

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_tmppi"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the binary starts")
}

fn scratch(name: &str) -> PathBuf {
    common::scratch("reliability", name)
}

fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    err
}

fn fails(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "succeeded: {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Waits until `path` exists (the spawned command got that far).
fn wait_for(path: &Path, child: &mut Child) {
    let start = Instant::now();
    while !path.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the command ended before {} appeared",
            path.display()
        );
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "{}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Stops `child` where it is (SIGSTOP): it keeps its files and locks open, and a
/// SIGKILL still ends it.
fn freeze(child: &Child) {
    let status = Command::new("kill")
        .args(["-STOP", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill -STOP {}", child.id());
}

/// The profile without its teacher's sections: the study's three stages only.
fn study_only() -> &'static str {
    &PROFILE[..PROFILE.find("[nav2d.teacher.collect]").unwrap()]
}

/// A study dataset and model, a teacher's model, and a finished evaluation, made once.
struct Fixture {
    root: PathBuf,
    profile: PathBuf,
    data: PathBuf,
    model: PathBuf,
    teacher: PathBuf,
    eval: PathBuf,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let root = scratch("fixture");
        let profile = root.join("rel.toml");
        std::fs::write(&profile, PROFILE).unwrap();
        let f = Fixture {
            data: root.join("data"),
            model: root.join("model"),
            teacher: root.join("model-teacher"),
            eval: root.join("eval"),
            profile,
            root,
        };
        let p = s(&f.profile);
        let teacher_data = f.root.join("data-teacher");
        ok(&tmppi(&[
            "collect",
            "--task",
            "nav2d",
            "--profile",
            p,
            "--out",
            s(&f.data),
        ]));
        ok(&tmppi(&[
            "collect",
            "--task",
            "nav2d",
            "--profile",
            p,
            "--teacher",
            "--out",
            s(&teacher_data),
        ]));
        ok(&tmppi(&[
            "train",
            "--data",
            s(&f.data),
            "--profile",
            p,
            "--out",
            s(&f.model),
        ]));
        ok(&tmppi(&[
            "train",
            "--data",
            s(&teacher_data),
            "--profile",
            p,
            "--out",
            s(&f.teacher),
        ]));
        ok(&tmppi(&eval_args(&f, &f.model, Some(&f.teacher), &f.eval)));
        f
    })
}

/// `eval` at one episode of K = 8 without moving obstacles; the last six arguments are
/// `--episodes 1 --samples 8 --moving 0`.
fn eval_args<'a>(
    f: &'a Fixture,
    model: &'a Path,
    teacher: Option<&'a Path>,
    out: &'a Path,
) -> Vec<&'a str> {
    let mut args = vec!["eval", "--task", "nav2d", "--profile", s(&f.profile)];
    args.extend(["--model", s(model), "--out", s(out)]);
    if let Some(t) = teacher {
        args.extend(["--teacher-model", s(t)]);
    }
    args.extend(["--episodes", "1", "--samples", "8", "--moving", "0"]);
    args
}

/// Writes the record `text` (a manifest or a card, edited) to `path` sealed with the
/// checksum of its new content, as a deliberate edit would.
fn reseal(path: &Path, text: &str) {
    let value: serde_json::Value = serde_json::from_str(text).unwrap();
    std::fs::write(path, tmppi_learn::record::seal(&value, "test").unwrap()).unwrap();
}

/// A copy of a folder (to damage without touching the fixture).
fn copy(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_file() && entry.file_name() != ".lock" {
            std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
        }
    }
}

#[test]
fn killed_collect_train_and_reproduce_restart_at_once_while_zombies() {
    let f = fixture();
    let root = scratch("kill");
    let p = s(&f.profile);
    // collect: killed after its first shard, not reaped (a zombie), started again.
    let data = root.join("data");
    let args = [
        "collect",
        "--task",
        "nav2d",
        "--profile",
        p,
        "--maps",
        "12",
        "--out",
        s(&data),
    ];
    let mut child = spawn(&args);
    wait_for(&data.join("manifest.json"), &mut child);
    child.kill().unwrap();
    let err = ok(&tmppi(&args));
    assert!(err.contains("6 of 6 shards"), "{err}");
    let _ = child.wait();
    // train: killed after its first epoch.
    let model = root.join("model");
    let args = [
        "train",
        "--data",
        s(&f.data),
        "--profile",
        p,
        "--epochs",
        "40",
        "--out",
        s(&model),
    ];
    let mut child = spawn(&args);
    wait_for(&model.join("train_state.json"), &mut child);
    child.kill().unwrap();
    ok(&tmppi(&args));
    let _ = child.wait();
    // reproduce: stopped in its first stage (so it still holds its folder however fast
    // the machine: on a fast one the whole run once ended before the second started),
    // a second one meanwhile refused by name, then the first killed.
    let study = root.join("study.toml");
    let slow = study_only().replacen("maps = 3\nsamples = 16", "maps = 40\nsamples = 64", 1);
    std::fs::write(&study, slow).unwrap();
    let run = root.join("run");
    let args = [
        "reproduce",
        "--task",
        "nav2d",
        "--profile",
        s(&study),
        "--out",
        s(&run),
    ];
    let mut child = spawn(&args);
    wait_for(&run.join("nav2d/data/manifest.json"), &mut child);
    freeze(&child);
    let err = fails(&tmppi(&args));
    assert!(err.contains("another tmppi process (pid"), "{err}");
    child.kill().unwrap();
    ok(&tmppi(&args));
    let _ = child.wait();
    // Whatever a lock file holds, it never blocks a folder.
    for junk in ["1", "hello world", ""] {
        std::fs::write(data.join(".lock"), junk).unwrap();
        ok(&tmppi(&[
            "collect",
            "--task",
            "nav2d",
            "--profile",
            p,
            "--maps",
            "12",
            "--out",
            s(&data),
        ]));
    }
}

#[test]
fn two_collects_started_together_never_call_the_folder_foreign() {
    let f = fixture();
    let data = scratch("together").join("data");
    let args = [
        "collect",
        "--task",
        "nav2d",
        "--profile",
        s(&f.profile),
        "--out",
        s(&data),
    ];
    let (a, b) = std::thread::scope(|scope| {
        let a = scope.spawn(|| tmppi(&args));
        let b = scope.spawn(|| tmppi(&args));
        (a.join().unwrap(), b.join().unwrap())
    });
    for o in [&a, &b] {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.success() || err.contains("another tmppi process"),
            "{err}"
        );
        assert!(!err.contains("not made by this version"), "{err}");
    }
    assert!(a.status.success() || b.status.success());
}

#[test]
fn a_finished_evaluation_is_verified_and_never_rewritten() {
    let f = fixture();
    let settings = std::fs::read(f.eval.join("settings.json")).unwrap();
    let finished = std::fs::read(f.eval.join("finished.json")).unwrap();
    let listed = String::from_utf8_lossy(&finished).into_owned();
    for file in [
        "episodes.csv",
        "report.md",
        "settings.json",
        "trajectories.png",
        "trajectories.svg",
    ] {
        assert!(listed.contains(file), "{file} is not in finished.json");
    }
    // The same request again: verified, already done.
    let err = ok(&tmppi(&eval_args(f, &f.model, Some(&f.teacher), &f.eval)));
    assert!(err.contains("already done"), "{err}");
    // Other settings, or settings that cannot run (16 moving obstacles on nav2d): refused,
    // and nothing of the finished folder changes.
    let mut more = eval_args(f, &f.model, Some(&f.teacher), &f.eval);
    let episodes = more.len() - 5;
    more[episodes] = "2";
    let err = fails(&tmppi(&more));
    assert!(
        err.contains("never rewritten") && err.contains("episodes"),
        "{err}"
    );
    let mut moving = eval_args(f, &f.model, Some(&f.teacher), &f.eval);
    let last = moving.len() - 1;
    moving[last] = "16";
    let err = fails(&tmppi(&moving));
    assert!(err.contains("moving_obstacles"), "{err}");
    assert_eq!(
        std::fs::read(f.eval.join("settings.json")).unwrap(),
        settings
    );
    assert_eq!(
        std::fs::read(f.eval.join("finished.json")).unwrap(),
        finished
    );
    // An edited file of a finished evaluation is named.
    let copy_dir = scratch("eval-copy").join("eval");
    copy(&f.eval, &copy_dir);
    let csv = copy_dir.join("episodes.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    std::fs::write(&csv, text.replacen("MPPI", "MPPJ", 1)).unwrap();
    let err = fails(&tmppi(&eval_args(f, &f.model, Some(&f.teacher), &copy_dir)));
    assert!(
        err.contains("episodes.csv") && err.contains("SHA-256"),
        "{err}"
    );
}

#[test]
fn models_keep_their_roles() {
    let f = fixture();
    let out = scratch("roles");
    // The study's model as the teacher's, and the two swapped: errors naming the folder,
    // and no folder claimed.
    for (model, teacher) in [(&f.model, &f.model), (&f.teacher, &f.model)] {
        let eval = out.join("eval");
        let err = fails(&tmppi(&eval_args(f, model, Some(teacher), &eval)));
        assert!(
            err.contains("was trained on") && err.contains("this role needs"),
            "{err}"
        );
        assert!(!eval.exists(), "a failed eval left {}", eval.display());
    }
    let card = std::fs::read_to_string(f.teacher.join("config.json")).unwrap();
    assert!(card.contains("\"labels\": \"teacher\""), "{card}");
    // The study's model as a DAgger driver.
    let data = out.join("dagger");
    let err = fails(&tmppi(&[
        "collect",
        "--task",
        "nav2d",
        "--profile",
        s(&f.profile),
        "--teacher",
        "--driver",
        s(&f.model),
        "--round",
        "1",
        "--out",
        s(&data),
    ]));
    assert!(
        err.contains("DAgger round is driven by a model trained on the teacher's"),
        "{err}"
    );
    assert!(!data.exists());
}

#[test]
fn damaged_datasets_are_named_and_finished_ones_never_rewritten() {
    let f = fixture();
    let root = scratch("damaged");
    let p = s(&f.profile);
    // An edited normaliser.json: training names it.
    let data = root.join("data");
    copy(&f.data, &data);
    let normaliser = data.join("normaliser.json");
    let text = std::fs::read_to_string(&normaliser).unwrap();
    std::fs::write(&normaliser, text.replacen('1', "2", 1)).unwrap();
    let model = root.join("model");
    let err = fails(&tmppi(&[
        "train",
        "--data",
        s(&data),
        "--profile",
        p,
        "--out",
        s(&model),
    ]));
    assert!(
        err.contains("normaliser.json") && err.contains("SHA-256"),
        "{err}"
    );
    assert!(!model.exists());
    // collect again on a finished dataset with a damaged shard: named, not re-collected.
    std::fs::write(&normaliser, text).unwrap();
    let shard = data.join("shard-00001.safetensors");
    let mut bytes = std::fs::read(&shard).unwrap();
    *bytes.last_mut().unwrap() ^= 1;
    std::fs::write(&shard, &bytes).unwrap();
    let err = fails(&tmppi(&[
        "collect",
        "--task",
        "nav2d",
        "--profile",
        p,
        "--out",
        s(&data),
    ]));
    assert!(
        err.contains("shard-00001.safetensors") && err.contains("never rewritten"),
        "{err}"
    );
    assert_eq!(std::fs::read(&shard).unwrap(), bytes);
    // An unfinished one: the damaged shard is collected again, said on stderr (not a
    // terminal here), and the stray temporary files of a killed writer are gone.
    let partial = root.join("partial");
    let args = [
        "collect",
        "--task",
        "nav2d",
        "--profile",
        p,
        "--out",
        s(&partial),
    ];
    let mut stop = args.to_vec();
    stop.extend(["--stop-after-shards", "1"]);
    ok(&tmppi(&stop));
    std::fs::write(partial.join("shard-00000.safetensors"), "damaged").unwrap();
    let stray = partial.join("shard-00002.safetensors.4242-0.tmp");
    std::fs::write(&stray, "half a shard").unwrap();
    let err = ok(&tmppi(&args));
    assert!(err.contains("collecting that shard again"), "{err}");
    assert!(!stray.exists());
}

#[test]
fn a_damaged_stage_of_a_finished_reproduction_is_named() {
    let run = scratch("repro");
    // A reproduction whose stages are the fixture's folders would need their
    // fingerprints; make one of its own (study stages only).
    let profile = run.join("study.toml");
    std::fs::write(&profile, study_only()).unwrap();
    let out = run.join("out");
    let args = [
        "reproduce",
        "--task",
        "nav2d",
        "--profile",
        s(&profile),
        "--out",
        s(&out),
    ];
    ok(&tmppi(&args));
    let shard = out.join("nav2d/data/shard-00000.safetensors");
    let mut bytes = std::fs::read(&shard).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&shard, &bytes).unwrap();
    let err = fails(&tmppi(&args));
    assert!(
        err.contains("shard-00000.safetensors") && err.contains("never rewritten"),
        "{err}"
    );
}

/// Issue 38, "a killed `run` into an old folder leaves the old `config.json`": a run
/// into an existing folder removes the old run's files (its summary first) before it
/// writes any, so a killed one leaves neither a summary nor any old file.
#[test]
fn a_killed_run_into_an_old_folder_leaves_no_file_of_the_old_run() {
    let out = scratch("rerun").join("run");
    let quick = [
        "run",
        "--task",
        "nav2d",
        "--samples",
        "8",
        "--horizon",
        "4",
        "--out",
        s(&out),
    ];
    ok(&tmppi(&quick));
    assert!(out.join("summary.json").exists());
    let slow = [
        "run",
        "--task",
        "nav2d",
        "--samples",
        "60000",
        "--horizon",
        "30",
        "--threads",
        "1",
        "--out",
        s(&out),
    ];
    let old = [
        "trajectory.csv",
        "obstacles.csv",
        "picture.png",
        "picture.svg",
    ];
    let mut child = spawn(&slow);
    let start = Instant::now();
    // The new config is written once every old file is gone (the summary first): it
    // is never seen beside one.
    loop {
        let config = std::fs::read_to_string(out.join("config.json")).unwrap_or_default();
        if config.contains("\"samples\": 60000") {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "no new config");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    let _ = child.wait();
    assert!(
        !out.join("summary.json").exists(),
        "a killed run left a summary"
    );
    for name in old {
        assert!(!out.join(name).exists(), "the old {name} is still there");
    }
}

/// Issue 38, "a forged `.made-by.json` of kind `run` lets a run overwrite a model's
/// `config.json`": a claim looks at what the folder holds, whatever its marker says.
#[test]
fn a_forged_marker_never_lets_a_command_into_another_kinds_folder() {
    let f = fixture();
    let root = scratch("forged");
    let model = root.join("model");
    copy(&f.model, &model);
    let card = std::fs::read(model.join("config.json")).unwrap();
    std::fs::write(model.join(".made-by.json"), "{\"kind\": \"run\"}").unwrap();
    let err = fails(&tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "8",
        "--out",
        s(&model),
    ]));
    assert!(
        err.contains(".safetensors`, which only a model folder (`tmppi train`) holds")
            && err.contains("whatever its `.made-by.json` says"),
        "{err}"
    );
    assert_eq!(std::fs::read(model.join("config.json")).unwrap(), card);
    // A dataset marked as a model, for train; an evaluation marked as a run set.
    let data = root.join("data");
    copy(&f.data, &data);
    std::fs::write(data.join(".made-by.json"), "{\"kind\": \"model\"}").unwrap();
    let err = fails(&tmppi(&[
        "train",
        "--data",
        s(&f.data),
        "--profile",
        s(&f.profile),
        "--out",
        s(&data),
    ]));
    assert!(err.contains("holds `manifest.json`"), "{err}");
    let eval = root.join("eval");
    copy(&f.eval, &eval);
    std::fs::write(eval.join(".made-by.json"), "{\"kind\": \"run-set\"}").unwrap();
    let err = fails(&tmppi(&[
        "run",
        "--task",
        "nav2d",
        "--samples",
        "8",
        "--seeds",
        "0-1",
        "--out",
        s(&eval),
    ]));
    assert!(
        err.contains("which only an evaluation folder (`tmppi eval`) holds"),
        "{err}"
    );
}

/// Issue 38, "the manifest's and the card's metadata are not checksummed": an edited
/// `samples`, `successes`, `epochs_run` or `best_validation_loss` was believed. Each
/// record carries the SHA-256 of its content; an edit is named by every command that
/// reads it.
#[test]
fn edited_metadata_of_a_manifest_or_a_card_is_never_believed() {
    let f = fixture();
    let root = scratch("metadata");
    for (field, from, to) in [
        ("successes", "\"successes\": ", "\"successes\": 99"),
        ("samples", "\"samples\": ", "\"samples\": 99"),
    ] {
        let data = root.join(format!("data-{field}"));
        copy(&f.data, &data);
        let manifest = data.join("manifest.json");
        let text = std::fs::read_to_string(&manifest).unwrap();
        let at = text.find(from).unwrap();
        let end = at + text[at..].find([',', '\n']).unwrap();
        std::fs::write(&manifest, format!("{}{to}{}", &text[..at], &text[end..])).unwrap();
        let model = root.join(format!("model-{field}"));
        for args in [
            vec!["dataset", "info", s(&data)],
            vec![
                "train",
                "--data",
                s(&data),
                "--profile",
                s(&f.profile),
                "--out",
                s(&model),
            ],
        ] {
            let err = fails(&tmppi(&args));
            assert!(
                err.contains("manifest.json")
                    && err.contains("does not match the SHA-256 it records"),
                "{field} {args:?}: {err}"
            );
        }
        assert!(!model.exists());
    }
    for (field, value) in [("epochs_run", "1000"), ("best_validation_loss", "1e-9")] {
        let model = root.join(format!("model-{field}"));
        copy(&f.model, &model);
        let config = model.join("config.json");
        let text = std::fs::read_to_string(&config).unwrap();
        let key = format!("\"{field}\": ");
        let at = text.find(&key).unwrap() + key.len();
        let end = at + text[at..].find([',', '\n']).unwrap();
        std::fs::write(&config, format!("{}{value}{}", &text[..at], &text[end..])).unwrap();
        let eval = root.join(format!("eval-{field}"));
        let err = fails(&tmppi(&eval_args(f, &model, None, &eval)));
        assert!(
            err.contains("config.json") && err.contains("does not match the SHA-256 it records"),
            "{field}: {err}"
        );
        assert!(!eval.exists());
    }
}

/// Issue 38, "a wrong hint": an input dataset that does not fit was refused with the
/// output folder's hint ("use another output folder or the same arguments").
#[test]
fn an_input_dataset_that_does_not_fit_gets_an_inputs_hint() {
    let f = fixture();
    let model = scratch("input-hint").join("model");
    let err = fails(&tmppi(&[
        "train",
        "--data",
        s(&f.data),
        "--data",
        s(&f.root.join("data-teacher")),
        "--profile",
        s(&f.profile),
        "--out",
        s(&model),
    ]));
    assert!(
        err.contains("data-teacher/manifest.json: the dataset")
            && err.contains("was collected with `")
            && err.contains("or train each on its own")
            && !err.contains("output folder"),
        "{err}"
    );
    assert!(!model.exists());
}

#[test]
fn candle_errors_carry_no_backtrace() {
    let f = fixture();
    let model = scratch("backtrace").join("model");
    copy(&f.model, &model);
    let config = model.join("config.json");
    let text = std::fs::read_to_string(&config).unwrap();
    // Sealed again after the edit, so the card is believed and candle meets weights of
    // the wrong shape.
    reseal(&config, &text.replace("\"d_model\": 16", "\"d_model\": 32"));
    let out = model.with_extension("eval");
    let o = Command::new(env!("CARGO_BIN_EXE_tmppi"))
        .args(eval_args(f, &model, None, &out))
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    let err = fails(&o);
    assert!(err.contains("model.safetensors"), "{err}");
    assert!(err.lines().count() <= 3, "{err}");
}

#[test]
fn oversized_models_name_their_sizes() {
    let f = fixture();
    let profile = scratch("huge").join("huge.toml");
    std::fs::write(
        &profile,
        PROFILE.replacen("encoder_layers = 1", "encoder_layers = 1000000", 1),
    )
    .unwrap();
    let out = profile.with_extension("model");
    let err = fails(&tmppi(&[
        "train",
        "--data",
        s(&f.data),
        "--profile",
        s(&profile),
        "--out",
        s(&out),
    ]));
    assert!(err.contains("encoder_layers = 1000000"), "{err}");
    assert!(!out.exists());
}

#[test]
fn held_out_maps_start_where_the_user_says_but_never_on_training_maps() {
    let f = fixture();
    let out = scratch("first-seed");
    let refused = out.join("train-maps");
    let mut args = eval_args(f, &f.model, None, &refused);
    args.extend(["--first-seed", "100000"]);
    let err = fails(&tmppi(&args));
    assert!(err.contains("training maps"), "{err}");
    assert!(!refused.exists());
    let eval = out.join("later");
    let mut args = eval_args(f, &f.model, None, &eval);
    args.extend(["--first-seed", "2000000"]);
    ok(&tmppi(&args));
    let episodes = std::fs::read_to_string(eval.join("episodes.csv")).unwrap();
    let seeds: Vec<&str> = episodes
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert!(
        !seeds.is_empty() && seeds.iter().all(|&s| s == "2000000"),
        "{seeds:?}"
    );
}

#[test]
fn run_drives_an_episode_with_a_learned_method() {
    let f = fixture();
    let out = scratch("run-method");
    let run = out.join("teacher");
    let args = [
        "run",
        "--task",
        "nav2d",
        "--samples",
        "8",
        "--method",
        "Teacher-TMPPI+candidate",
        "--teacher-model",
        s(&f.teacher),
        "--out",
        s(&run),
    ];
    ok(&tmppi(&args));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["method"], "Teacher-TMPPI+candidate");
    assert!(
        summary["model"]
            .as_str()
            .unwrap()
            .ends_with("model-teacher")
    );
    assert!(run.join("picture.png").exists() && run.join("trajectory.csv").exists());
    // Without its model, with the other role's model, or a matched baseline: refused
    // before anything is written.
    for (more, says) in [
        (
            vec!["--method", "TransformerMPPI"],
            "needs the study's model",
        ),
        (
            vec!["--method", "Teacher-TMPPI", "--teacher-model", s(&f.model)],
            "trained on the study's labels",
        ),
        (
            vec!["--method", "MPPI-compute-matched"],
            "with that --samples",
        ),
        (vec!["--method", "MPPJ"], "is not a method"),
    ] {
        let refused = out.join("refused");
        let mut all = vec![
            "run",
            "--task",
            "nav2d",
            "--samples",
            "8",
            "--out",
            s(&refused),
        ];
        all.extend(more);
        let err = fails(&tmppi(&all));
        assert!(err.contains(says), "{err}");
        assert!(!refused.exists(), "{err}");
    }
    // A track is racing's: nav2d's evaluation refuses it by name.
    let eval_out = out.join("eval");
    let mut eval = eval_args(f, &f.model, None, &eval_out);
    eval.extend(["--track", "/no/track.csv"]);
    let err = fails(&tmppi(&eval));
    assert!(err.contains("track"), "{err}");
}

/// `dir/name` made a symbolic link to `/dev/zero` (a file that never ends).
fn link_to_dev_zero(dir: &Path, name: &str) {
    let path = dir.join(name);
    let _ = std::fs::remove_file(&path);
    std::os::unix::fs::symlink("/dev/zero", &path).unwrap();
}

#[test]
fn every_kind_of_file_linked_to_dev_zero_is_refused_by_name() {
    let f = fixture();
    let root = scratch("dev-zero");
    let p = s(&f.profile);
    let refused = |o: &Output, name: &str| {
        let err = fails(o);
        assert!(
            err.contains(name) && err.contains("not a regular file"),
            "{name}: {err}"
        );
    };
    // The dataset's files, read by train.
    for name in [
        "manifest.json",
        "normaliser.json",
        "shard-00000.safetensors",
    ] {
        let data = root.join(format!("data-{name}"));
        copy(&f.data, &data);
        link_to_dev_zero(&data, name);
        let out = root.join(format!("model-from-{name}"));
        refused(
            &tmppi(&[
                "train",
                "--data",
                s(&data),
                "--profile",
                p,
                "--out",
                s(&out),
            ]),
            name,
        );
    }
    // The model's files, read by eval.
    for name in [
        "config.json",
        "model.safetensors",
        "normaliser.json",
        "history.csv",
    ] {
        let model = root.join(format!("model-{name}"));
        copy(&f.model, &model);
        link_to_dev_zero(&model, name);
        let out = root.join(format!("eval-of-{name}"));
        refused(&tmppi(&eval_args(f, &model, None, &out)), name);
    }
    // A training state, read when a killed training resumes.
    let killed = root.join("killed-training");
    std::fs::create_dir_all(&killed).unwrap();
    std::fs::copy(f.model.join(".made-by.json"), killed.join(".made-by.json")).unwrap();
    link_to_dev_zero(&killed, "train_state.json");
    refused(
        &tmppi(&[
            "train",
            "--data",
            s(&f.data),
            "--profile",
            p,
            "--out",
            s(&killed),
        ]),
        "train_state.json",
    );
    // A finished evaluation's record, a file it lists, and a folder's marker.
    for name in ["finished.json", "report.md", ".made-by.json"] {
        let eval = root.join(format!("eval-{name}"));
        copy(&f.eval, &eval);
        link_to_dev_zero(&eval, name);
        refused(
            &tmppi(&eval_args(f, &f.model, Some(&f.teacher), &eval)),
            name,
        );
    }
    // A profile and a track file.
    link_to_dev_zero(&root, "profile.toml");
    let profile = root.join("profile.toml");
    refused(
        &tmppi(&["collect", "--task", "nav2d", "--profile", s(&profile)]),
        "profile.toml",
    );
    link_to_dev_zero(&root, "track.csv");
    let track = root.join("track.csv");
    let out = root.join("run-on-dev-zero");
    refused(
        &tmppi(&[
            "run",
            "--task",
            "racing",
            "--track",
            s(&track),
            "--out",
            s(&out),
        ]),
        "track.csv",
    );
}

/// A circle of radius 20 m as a track CSV, its points starting `offset` of 120 along.
fn circle_track(offset: usize) -> String {
    let mut csv = String::from("# x_m,y_m,w_tr_right_m,w_tr_left_m\n");
    for i in 0..120 {
        let a = ((i + offset) % 120) as f64 / 120.0 * std::f64::consts::TAU;
        csv.push_str(&format!("{},{},2.6,2.6\n", 20.0 * a.cos(), 20.0 * a.sin()));
    }
    csv
}

#[test]
fn an_edited_track_profile_or_model_is_never_already_done() {
    let f = fixture();
    let root = scratch("edited-inputs");
    // A track: a racing model on the built-in track, evaluated on a track file; the file
    // then edited so that only its content differs (the same circle, started elsewhere:
    // the same length and number of points).
    let racing = root.join("racing.toml");
    std::fs::write(&racing, study_only().replace("[nav2d.", "[racing.")).unwrap();
    let (data, model) = (root.join("racing-data"), root.join("racing-model"));
    let r = s(&racing);
    ok(&tmppi(&[
        "collect",
        "--task",
        "racing",
        "--profile",
        r,
        "--out",
        s(&data),
    ]));
    ok(&tmppi(&[
        "train",
        "--data",
        s(&data),
        "--profile",
        r,
        "--out",
        s(&model),
    ]));
    let track = root.join("circle.csv");
    std::fs::write(&track, circle_track(0)).unwrap();
    let eval = root.join("racing-eval");
    let args = [
        "eval",
        "--task",
        "racing",
        "--profile",
        r,
        "--model",
        s(&model),
        "--track",
        s(&track),
        "--out",
        s(&eval),
        "--episodes",
        "1",
        "--samples",
        "8",
        "--moving",
        "0",
    ];
    ok(&tmppi(&args));
    assert!(ok(&tmppi(&args)).contains("already done"));
    std::fs::write(&track, circle_track(30)).unwrap();
    let err = fails(&tmppi(&args));
    assert!(
        err.contains("never rewritten") && err.contains("sha256"),
        "{err}"
    );
    // A profile: a setting of the file changed, the same command.
    let profile = root.join("edited.toml");
    std::fs::write(&profile, PROFILE).unwrap();
    let eval = root.join("nav-eval");
    let mut args = eval_args(f, &f.model, None, &eval);
    args[4] = s(&profile);
    ok(&tmppi(&args));
    std::fs::write(
        &profile,
        PROFILE.replacen("[nav2d.eval]\n", "[nav2d.eval]\nfirst_seed = 1000007\n", 1),
    )
    .unwrap();
    let err = fails(&tmppi(&args));
    assert!(
        err.contains("never rewritten") && err.contains("first_seed"),
        "{err}"
    );
    // A model: its folder's files replaced by another model's (trained with another seed).
    let model = root.join("model");
    copy(&f.model, &model);
    let eval = root.join("model-eval");
    ok(&tmppi(&eval_args(f, &model, None, &eval)));
    let other = root.join("other-model");
    let reseeded = root.join("reseeded.toml");
    std::fs::write(&reseeded, PROFILE.replacen("seed = 0", "seed = 1", 1)).unwrap();
    ok(&tmppi(&[
        "train",
        "--data",
        s(&f.data),
        "--profile",
        s(&reseeded),
        "--out",
        s(&other),
    ]));
    copy(&other, &model);
    let err = fails(&tmppi(&eval_args(f, &model, None, &eval)));
    assert!(
        err.contains("never rewritten") && err.contains("model"),
        "{err}"
    );
}

#[test]
fn a_dataset_made_again_with_other_content_is_never_already_done() {
    let f = fixture();
    let root = scratch("edited-dataset");
    let (data, model) = (root.join("data"), root.join("model"));
    copy(&f.data, &data);
    let args = [
        "train",
        "--data",
        s(&data),
        "--profile",
        s(&f.profile),
        "--out",
        s(&model),
    ];
    ok(&tmppi(&args));
    assert!(ok(&tmppi(&args)).contains("already done"));
    // Other content of the same shape: a value of a shard changed, its checksum in the
    // manifest updated and the manifest sealed again (a dataset made again elsewhere
    // and copied in: the same maps and examples, other plans).
    let shard = data.join("shard-00000.safetensors");
    let mut bytes = std::fs::read(&shard).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 1;
    std::fs::write(&shard, &bytes).unwrap();
    let manifest = data.join("manifest.json");
    let text = std::fs::read_to_string(&manifest).unwrap();
    let old = tmppi_learn::files::sha256_of_file(&f.data.join("shard-00000.safetensors")).unwrap();
    let new = tmppi_learn::files::sha256_hex(&bytes);
    reseal(&manifest, &text.replace(&old, &new));
    let err = fails(&tmppi(&args));
    assert!(err.contains("datasets_sha256"), "{err}");
}

#[test]
fn huge_eval_samples_are_refused_before_any_work() {
    let f = fixture();
    let out = scratch("huge-eval").join("eval");
    let mut args = eval_args(f, &f.model, None, &out);
    let samples = args.iter().position(|a| *a == "--samples").unwrap() + 1;
    args[samples] = "200000000";
    let err = fails(&tmppi(&args));
    assert!(
        err.contains("eval.samples") && err.contains("GiB of planning buffers"),
        "{err}"
    );
    assert!(!out.exists());
}
