//! `coudepth eval`: evaluate a run's checkpoint on the test sets, or run the Middlebury check.

use crate::common::{ConfigArgs, mkdir};
use anyhow::{Context, Result, bail};
use coudepth::Config;
use coudepth::data::io;
use coudepth::data::splits::Group;
use coudepth::eval::middlebury::{Aloe, adapt_and_measure};
use coudepth::eval::suite::{TestSet, stereo_suite, suite_markdown};
use coudepth::train::{StereoLearner, checkpoint};
use std::path::{Path, PathBuf};

/// Arguments of `coudepth eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Run directory written by `coudepth pretrain` (its config.toml and checkpoint/ are used).
    #[arg(long)]
    run: Option<PathBuf>,
    /// `synthetic` (the run's test sets) or `middlebury` (the Aloe pair under --root).
    #[arg(long, default_value = "synthetic")]
    dataset: String,
    /// Dataset root (middlebury: the folder with aloeL.jpg, aloeR.jpg, aloeGT.png).
    #[arg(long)]
    root: Option<PathBuf>,
    /// Test groups to evaluate (comma-separated; default: the run's online and other group).
    #[arg(long)]
    groups: Option<String>,
    /// Also evaluate an untrained network and a constant-depth baseline.
    #[arg(long)]
    baselines: bool,
    /// Middlebury: adaptation steps on the pair.
    #[arg(long, default_value_t = 200)]
    adapt_steps: usize,
    /// Output directory (default: RUN/eval).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    cfg: ConfigArgs,
}

/// Loads a run's config (with the command line's overrides on top) and its learner.
pub fn load_run(run: &Path, args: &ConfigArgs) -> Result<(Config, StereoLearner)> {
    let mut cfg = Config::load(&run.join("config.toml"))
        .with_context(|| format!("reading the config of run {}", run.display()))?;
    for s in &args.overrides {
        cfg.set(s)?;
    }
    if let Some(d) = &args.device {
        cfg.runtime.device = d.clone();
    }
    coudepth::device::set_threads(args.threads.unwrap_or(cfg.runtime.threads));
    let device = coudepth::device::parse_device(&cfg.runtime.device)?;
    let mut learner = StereoLearner::new(&cfg, device)?;
    checkpoint::load_model(&run.join("checkpoint"), &mut learner.vs)?;
    Ok((cfg, learner))
}

/// Evaluates and writes `out/{metrics.json, metrics.md, qualitative.png}`; returns the markdown.
pub fn evaluate_into(
    cfg: &Config,
    learner: &StereoLearner,
    groups: &[Group],
    baselines: bool,
    out: &Path,
) -> Result<String> {
    mkdir(out)?;
    let sets: Vec<TestSet> = groups.iter().map(|g| TestSet::render(cfg, *g)).collect();
    let suite = stereo_suite(cfg, learner, "pretrained", &sets, baselines)?;
    let md = suite_markdown(
        &suite,
        "Stereo depth on the synthetic test sets (metric depth from calibration, no scaling)",
    );
    std::fs::write(out.join("metrics.md"), &md)?;
    std::fs::write(
        out.join("metrics.json"),
        serde_json::to_string_pretty(&suite)?,
    )?;
    // Qualitative: a few frames per set — image, GT, prediction.
    let mut rows = Vec::new();
    for s in &sets {
        let n = s.samples.len();
        for i in [0, n / 3, 2 * n / 3] {
            if let Some(x) = s.samples.get(i) {
                let gt = if cfg.eval.stereo_left_gt {
                    x.depth_left.clone()
                } else {
                    x.depth_right.clone()
                };
                let img = if cfg.eval.stereo_left_gt {
                    x.left.clone()
                } else {
                    x.right.clone()
                };
                if let Some(gt) = gt {
                    rows.push((
                        img,
                        gt,
                        vec![learner.predict_depth(x, cfg.eval.stereo_left_gt)?],
                    ));
                }
            }
        }
    }
    io::save_rgb(
        &coudepth::report::qualitative(&rows),
        &out.join("qualitative.png"),
    )?;
    Ok(md)
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    let Some(run) = &a.run else {
        bail!("--run RUN_DIR is required (a directory written by coudepth pretrain)")
    };
    let (cfg, learner) = load_run(run, &a.cfg)?;
    match a.dataset.as_str() {
        "synthetic" => {
            let groups: Vec<Group> = match &a.groups {
                Some(g) => g
                    .split(',')
                    .map(|s| Group::parse(s.trim()))
                    .collect::<Result<_, _>>()?,
                None => vec![
                    Group::parse(&cfg.data.online_group)?,
                    Group::parse(&cfg.data.other_group)?,
                ],
            };
            let out = a.out.clone().unwrap_or_else(|| run.join("eval"));
            let md = evaluate_into(&cfg, &learner, &groups, a.baselines, &out)?;
            println!("{md}");
            println!("wrote {}", out.display());
        }
        "middlebury" => {
            let root = a
                .root
                .clone()
                .unwrap_or_else(|| PathBuf::from("../shared/data/middlebury2006_aloe"));
            let aloe = Aloe::load(&root)?;
            let r = adapt_and_measure(&learner, &aloe, 288, 320, a.adapt_steps, cfg.pretrain.lr)?;
            println!(
                "Middlebury 2006 Aloe, left disparity at 1282x1110 (network input {}x{}):",
                r.resolution.0, r.resolution.1
            );
            println!("| | EPE px | bad-1 | bad-2 | bad-3 | stereo loss |");
            println!("|---|---:|---:|---:|---:|---:|");
            println!(
                "| no adaptation | {:.2} | {:.3} | {:.3} | {:.3} | {:.4} |",
                r.before.epe, r.before.bad1, r.before.bad2, r.before.bad3, r.loss_before
            );
            println!(
                "| after {} steps | {:.2} | {:.3} | {:.3} | {:.3} | {:.4} |",
                r.steps, r.after.epe, r.after.bad1, r.after.bad2, r.after.bad3, r.loss_after
            );
            if let Some(out) = &a.out {
                mkdir(out)?;
                std::fs::write(
                    out.join("middlebury.json"),
                    serde_json::to_string_pretty(&r)?,
                )?;
            }
        }
        d => bail!("unknown --dataset '{d}' (known: synthetic, middlebury)"),
    }
    Ok(())
}
