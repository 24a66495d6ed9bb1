//! `coudepth eval`.

use anyhow::Result;

/// Arguments of `coudepth eval`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the command.
pub fn run(_a: Args) -> Result<()> {
    anyhow::bail!("not built yet")
}
