//! `coudepth report`: print a run directory's evaluation tables.

use anyhow::{Context, Result};
use std::path::PathBuf;

/// Arguments of `coudepth report`.
#[derive(clap::Args)]
pub struct Args {
    /// A run directory (its eval/metrics.md is printed; `coudepth eval` writes it).
    run: PathBuf,
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    for p in [a.run.join("report.md"), a.run.join("eval").join("metrics.md")] {
        if p.exists() {
            let t = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
            println!("{t}");
            return Ok(());
        }
    }
    anyhow::bail!("{} has no report.md or eval/metrics.md: run coudepth eval --run {} first", a.run.display(), a.run.display())
}
