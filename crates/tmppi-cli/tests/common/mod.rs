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

/// A new empty folder for one test (`what` names the test file, `name` the test).
pub fn scratch(what: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tmppi-{what}-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A profile small enough for a test: every stage of navigation in seconds.
pub const TINY_PROFILE: &str = r#"
name = "tiny"

[nav2d.collect]
maps = 3
samples = 16
maps_per_shard = 2

[nav2d.train]
d_model = 16
heads = 2
encoder_layers = 1
decoder_layers = 1
feed_forward = 32
dropout = 0.1
batch_size = 64
learning_rate = 1e-3
epochs = 2
patience = 5
seed = 0
huber_delta = 1.0

[nav2d.eval]
episodes = 2
samples = [16, 32]
moving_obstacles = [0, 3]

[nav2d.teacher.collect]
maps = 3
samples = 16
maps_per_shard = 2

[nav2d.teacher.collect.teacher]
samples = 64
iterations = 2
temperature = 1.0
repeat_every = 2

[nav2d.teacher.train]
d_model = 16
heads = 2
encoder_layers = 1
decoder_layers = 1
feed_forward = 32
dropout = 0.0
batch_size = 64
learning_rate = 1e-3
epochs = 2
patience = 5
seed = 0
huber_delta = 0.0

[nav2d.teacher.dagger]
rounds = 1
samples = 16
"#;
