//! Small file helpers of the binary.

use std::path::Path;

use anyhow::Result;

pub use tmppi_learn::files::write_atomic;

/// Writes `value` as pretty JSON to `path` atomically.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    Ok(write_atomic(path, text.as_bytes())?)
}
