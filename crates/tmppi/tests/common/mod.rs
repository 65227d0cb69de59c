//! Test systems shared by the integration tests and the benchmark: the user-style
//! unicycle of `tmppi::demo`.

pub use tmppi::demo::Unicycle;
