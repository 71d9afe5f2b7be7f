//! `vla bench` — being written; see the issue tracker.

use anyhow::{bail, Result};

#[derive(clap::Args)]
pub struct BenchArgs {}

pub fn run(_args: BenchArgs) -> Result<()> {
    bail!("vla bench is not available in this build yet")
}
