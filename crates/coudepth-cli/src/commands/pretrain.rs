//! `coudepth pretrain`.

use anyhow::Result;

/// Arguments of `coudepth pretrain`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the command.
pub fn run(_a: Args) -> Result<()> {
    anyhow::bail!("not built yet")
}
