//! `coudepth pretrain`: self-supervised pre-training on the pre-training split.

use crate::common::{ConfigArgs, bar};
use anyhow::Result;
use coudepth::train::pretrain::pretrain;
use std::path::PathBuf;

/// Arguments of `coudepth pretrain`.
#[derive(clap::Args)]
pub struct Args {
    /// stereo or sfm (overrides `mode`).
    #[arg(long)]
    mode: Option<coudepth::Mode>,
    /// Run directory (config.toml, pretrain.csv, checkpoint/); an existing one is resumed.
    #[arg(long, default_value = "runs/pretrain")]
    out: PathBuf,
    #[command(flatten)]
    cfg: ConfigArgs,
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    let mut cfg = a.cfg.resolve()?;
    if let Some(m) = a.mode {
        cfg.mode = m;
    }
    let pb = bar(1, "pretrain");
    let (_, state) = pretrain(&cfg, &a.out, None, &mut |p| {
        pb.set_length(p.total as u64);
        pb.set_position(p.step as u64);
        pb.set_message(format!("e{} {:.4}", p.epoch, p.loss));
    })?;
    pb.finish_and_clear();
    println!(
        "pre-training finished: {} steps, running loss {:.4} (var {:.2e}); checkpoint in {}",
        state.step,
        state.loss_mean,
        state.loss_var,
        a.out.join("checkpoint").display()
    );
    Ok(())
}
