//! The binary writes its files through the library's one atomic writer.

pub use tmppi_learn::files::{write_atomic, write_json};
