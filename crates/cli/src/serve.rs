//! `vla serve` — being written; see the issue tracker.

use anyhow::{bail, Result};

#[derive(clap::Args)]
pub struct ServeArgs {}

pub fn run(_args: ServeArgs) -> Result<()> {
    bail!("vla serve is not available in this build yet")
}
