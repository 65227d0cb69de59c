//! Integration tests of tmppi-learn: collection and datasets, the model, training.

mod collect;
mod model;

use std::path::PathBuf;

/// A fresh (absent) scratch folder for the test `name`, in Cargo's `target/tmp` (the
/// previous run's removed first, so nothing gathers in the system's temporary folder;
/// unique within one run of the tests, not between two at once).
pub fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("tmppi-learn-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}
