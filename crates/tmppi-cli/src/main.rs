//! The `tmppi` command-line tool.

use clap::Parser;

/// Sampling-based model predictive control (MPPI) with a learned warm start.
#[derive(Parser)]
#[command(name = "tmppi", version, about)]
struct Cli {}

fn main() -> anyhow::Result<()> {
    let _cli = Cli::parse();
    Ok(())
}
