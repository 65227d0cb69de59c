//! Integration tests of tmppi-learn: collection and datasets, the model, training.

mod collect;
mod model;

use std::path::PathBuf;

/// A fresh (absent) scratch folder of this test process, unique per `name`.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tmppi-learn-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}
