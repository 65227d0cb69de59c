//! What the binary's end-to-end tests share.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs the binary to the end.
pub fn tmppi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tmppi"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// A new empty folder for one test (`what` names the test file, `name` the test), in
/// Cargo's `target/tmp`: the previous run's is removed first, so a failed test's files
/// stay for a look until the next run and nothing gathers in the system's temporary
/// folder. The names are unique within one run of the tests: two runs at once in one
/// checkout (a debug and a release one, or a runner with a process per test) would
/// share them.
pub fn scratch(what: &str, name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("tmppi-{what}-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A profile small enough for a test: every stage of navigation in seconds
/// (`tiny.toml`, which the Python tests read too).
pub const TINY_PROFILE: &str = include_str!("tiny.toml");
