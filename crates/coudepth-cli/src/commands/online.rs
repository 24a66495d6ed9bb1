//! `coudepth online`: continual online learning over the ordered online stream, from a
//! pre-trained run.

use crate::common::{ConfigArgs, bar};
use anyhow::{Context, Result};
use coudepth::Config;
use coudepth::data::groups::online_data;
use coudepth::data::sets::SampleSet;
use coudepth::data::splits::Group;
use coudepth::eval::boundaries::boundary_spikes;
use coudepth::train::online::{OnlineInputs, read_log, run_online};
use coudepth::train::{Learner, RunDir};
use std::path::{Path, PathBuf};

/// Arguments of `coudepth online`.
#[derive(clap::Args)]
pub struct Args {
    /// The pre-training run to start from (its config and checkpoint).
    #[arg(long)]
    from: PathBuf,
    /// stereo or sfm (must match the pre-training run).
    #[arg(long)]
    mode: Option<coudepth::Mode>,
    /// ft, comoda, reg, rep or prop (overrides online.method).
    #[arg(long)]
    method: Option<coudepth::config::Method>,
    /// Learn online on a real dataset instead: kitti, vkitti or nyu (with --root).
    #[arg(long)]
    dataset: Option<crate::common::RealDataset>,
    /// Root folder of --dataset.
    #[arg(long)]
    root: Option<PathBuf>,
    /// Run directory (an existing one is resumed).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    cfg: ConfigArgs,
}

/// Everything an online run needs, built from a pre-training run.
pub struct Prepared {
    /// Resolved config.
    pub cfg: Config,
    /// The pre-trained learner.
    pub learner: Learner,
    /// Tracker initial (μ, σ²).
    pub tracker_init: (f64, f64),
}

/// Loads the pre-trained learner of `from` under `cfg`, and the tracker's initial statistics
/// (`online.tracker_init`; a calibration runs on `pre`, the replay source, when `from` holds none).
pub fn prepare(cfg: Config, from: &Path, pre: &dyn SampleSet) -> Result<Prepared> {
    let run = RunDir::new(from);
    let learner = run.learner(&cfg).with_context(|| format!("loading the pre-trained model of {}", from.display()))?;
    let tracker_init =
        run.online_tracker_init(&cfg, &learner, pre).with_context(|| format!("the loss statistics of {}", from.display()))?;
    Ok(Prepared { cfg, learner, tracker_init })
}

/// Runs one online run with a progress bar; returns the learner and state.
pub fn run_with_bar(
    p: Prepared,
    stream: &dyn SampleSet,
    pre: &dyn SampleSet,
    out: &Path,
) -> Result<(Learner, coudepth::train::online::OnlineState)> {
    let pb = bar(stream.count() as u64, p.cfg.online.method.name());
    let inputs = OnlineInputs { stream, pretrain_set: pre, tracker_init: p.tracker_init, stop_after: None };
    let r = run_online(&p.cfg, p.learner, &inputs, out, &mut |r| {
        pb.set_position(r.position as u64 + 1);
        pb.set_message(format!("{} {}", r.domain, if r.replay { "replay" } else { "online" }));
    })?;
    pb.finish_and_clear();
    Ok(r)
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    let mut cfg = crate::common::config_of_run(&a.from, &a.cfg)?;
    crate::common::check_mode(&a.from, &cfg, a.mode)?;
    if let Some(m) = a.method {
        cfg.online.method = m;
    }
    if let Some(d) = a.dataset {
        let Some(root) = &a.root else { anyhow::bail!("--dataset {d:?} needs --root DATASET_ROOT") };
        let g = crate::common::use_real_dataset(&mut cfg, d, root);
        cfg.data.online_group = g;
        if cfg.data.other_group == cfg.data.online_group {
            cfg.data.other_group = if g == Group::Outdoor { Group::Weather } else { Group::Outdoor };
        }
    }
    let (stream, pre) = online_data(&cfg)?;
    let p = prepare(cfg.clone(), &a.from, pre.as_ref())?;
    let (_, state) = run_with_bar(p, stream.as_ref(), pre.as_ref(), &a.out)?;
    println!(
        "online ({}): {} steps over {} frames, {} skipped; replay memory {} frames / {} bytes; run in {}",
        cfg.online.method,
        state.step,
        stream.count(),
        state.skipped,
        state.replay.entries.len(),
        state.replay.bytes(),
        a.out.display()
    );
    let spikes = boundary_spikes(&read_log(&a.out.join("online.csv"))?, &state.boundaries, 5);
    if !spikes.is_empty() {
        println!("\n| true boundary (stream position) | new domain | max D_t in next 5 frames | median D_t | rank of that D_t |");
        println!("|---:|---|---:|---:|---:|");
        for s in spikes {
            println!("| {} | {} | {:.2} | {:.3} | {} |", s.position, s.domain, s.max_d_t, s.median_d_t, s.rank);
        }
    }
    Ok(())
}
