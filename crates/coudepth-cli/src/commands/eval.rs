//! `coudepth eval`: evaluate a run's checkpoint on the test sets, or run the Middlebury check.

use crate::common::{ConfigArgs, RealDataset, mkdir};
use anyhow::{Context, Result, bail};
use coudepth::config::Group;
use coudepth::data::io;
use coudepth::eval::stereo_benchmark::{adapt_and_measure, default_size};
use coudepth::eval::suite::{TestSet, suite};
use coudepth::report::suite_markdown;
use coudepth::train::{Learner, RunDir};
use coudepth::{Config, Mode};
use std::path::{Path, PathBuf};

/// What `coudepth eval` measures on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum EvalDataset {
    /// The run's synthetic test sets.
    #[value(name = "synthetic")]
    Synthetic,
    /// KITTI raw's Eigen test frames under --root.
    #[value(name = "kitti")]
    Kitti,
    /// Virtual KITTI 2's test split under --root.
    #[value(name = "vkitti")]
    Vkitti,
    /// NYU v2's 654 test frames under --root.
    #[value(name = "nyu")]
    Nyu,
    /// Middlebury stereo (2006 Aloe, a 2014/2021 scene or a folder of scenes).
    #[value(name = "middlebury")]
    Middlebury,
    /// KITTI 2015 stereo.
    #[value(name = "kitti2015")]
    Kitti2015,
    /// RGB-D frames with poses from a Kinect (TUM layout).
    #[value(name = "kinect")]
    Kinect,
    /// RGB-D frames with poses from ICL-NUIM.
    #[value(name = "iclnuim")]
    Iclnuim,
    /// Consecutive KITTI frames `ch8_00000N.png`, no ground truth.
    #[value(name = "kitti-frames")]
    KittiFrames,
}

impl EvalDataset {
    /// The name given on the command line (also the output file's stem).
    fn name(self) -> String {
        clap::ValueEnum::to_possible_value(&self).map(|v| v.get_name().to_string()).unwrap_or_default()
    }
}

/// Arguments of `coudepth eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Run directory written by `coudepth pretrain` (its config.toml and checkpoint/ are used).
    #[arg(long)]
    run: Option<PathBuf>,
    /// `synthetic` (the run's test sets), `kitti` / `vkitti` / `nyu` (the test split of the real
    /// dataset under --root: KITTI's Eigen frames, vKITTI's last 10 %, NYU's 654 frames),
    /// `middlebury` (Middlebury 2006 Aloe, a 2014/2021 scene or a folder of scenes under --root),
    /// `kitti2015` (KITTI 2015 stereo under --root or --root/training), or the
    /// real-frame geometry checks `kinect`, `iclnuim` (RGB-D with poses) and `kitti-frames`
    /// (consecutive frames `ch8_00000N.png`, no ground truth).
    #[arg(long, value_enum, default_value_t = EvalDataset::Synthetic)]
    dataset: EvalDataset,
    /// Dataset root (middlebury: aloeL.jpg, aloeR.jpg, aloeGT.png, or im0.png, im1.png, disp0.pfm,
    /// calib.txt; kitti2015: image_2/, image_3/, disp_occ_0/).
    #[arg(long)]
    root: Option<PathBuf>,
    /// Test groups to evaluate (comma-separated; default: the run's online and other group).
    #[arg(long, value_enum, value_delimiter = ',')]
    groups: Vec<Group>,
    /// Also evaluate an untrained network and a constant-depth baseline.
    #[arg(long)]
    baselines: bool,
    /// Stereo benchmarks: adaptation steps on the pairs (default 200), Adam at the run's
    /// `pretrain.lr` under its `pretrain.lr_schedule` on the run's stereo loss (`--set` changes
    /// any of them; `--set loss.stereo_occlusion_mask=true` leaves the pixels hidden in the
    /// other view out of the photometric term, as a real pair's occlusions ask). Real-frame checks
    /// (kinect, iclnuim, kitti-frames): online SfM steps on the sequence's own consecutive
    /// pairs before predicting, as `online`/`stream` learn from a camera (default 0: the
    /// pre-trained networks as they are; with N > 0 both are printed).
    #[arg(long)]
    adapt_steps: Option<usize>,
    /// Stereo benchmarks: also measure the errors after every N adaptation steps (a row each;
    /// measuring does not change the adaptation), to see how far the adaptation has gone
    /// in one run.
    #[arg(long)]
    adapt_every: Option<usize>,
    /// Stereo benchmarks: network input WxH (default: the native resolution rounded to
    /// multiples of 32).
    #[arg(long)]
    size: Option<String>,
    /// Stereo benchmarks: evaluate at most this many pairs (0 = all).
    #[arg(long, default_value_t = 0)]
    pairs: usize,
    /// Output directory (default: RUN/eval).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    cfg: ConfigArgs,
}

/// Loads a run's config (with the command line's overrides on top) and its learner.
pub fn load_run(run: &Path, args: &ConfigArgs) -> Result<(Config, Learner)> {
    let run = RunDir::new(run);
    let mut cfg = run.config().with_context(|| format!("reading the config of run {}", run.path().display()))?;
    for s in &args.overrides {
        cfg.set(s)?;
    }
    if let Some(d) = &args.device {
        cfg.runtime.device = d.clone();
    }
    coudepth::device::set_threads(args.threads.unwrap_or(cfg.runtime.threads))?;
    let learner = run.learner(&cfg)?;
    Ok((cfg, learner))
}

/// Evaluates `learners` (with baselines if asked) and writes `out/{metrics.json, metrics.md,
/// qualitative.png}`; returns the markdown.
pub fn evaluate_into(cfg: &Config, learners: &[(&str, &Learner)], groups: &[Group], baselines: bool, out: &Path) -> Result<String> {
    mkdir(out)?;
    let sets: Vec<TestSet> = groups.iter().map(|g| TestSet::load(cfg, *g)).collect::<coudepth::Result<_>>()?;
    let result = suite(cfg, learners, &sets, baselines)?;
    // Frames left out are said on stderr; an evaluation of 0 frames is an error.
    if let Some((_, row)) = result.rows.last() {
        for (set, r) in row {
            if r.dropped > 0 {
                eprintln!(
                    "warning: test set `{set}`: {} of {} frames left out (no ground truth, or no valid ground-truth pixel; RUST_LOG=debug names them)",
                    r.dropped,
                    r.dropped + r.frames
                );
            }
            if r.frames == 0 {
                bail!("test set `{set}`: 0 frames could be evaluated ({} had no usable ground truth)", r.dropped);
            }
        }
    }
    let what = if cfg.data.dataset == coudepth::config::Dataset::Real {
        let names: Vec<&str> = groups
            .iter()
            .map(|g| match g {
                Group::Outdoor => "KITTI",
                Group::Indoor => "NYU v2",
                Group::Weather => "Virtual KITTI 2",
            })
            .collect();
        format!("the {} test set", names.join(" and "))
    } else {
        "the synthetic test sets".to_string()
    };
    let title = match cfg.mode {
        Mode::Stereo => format!("Stereo depth on {what} (metric depth from calibration, no scaling)"),
        Mode::Sfm => format!("SfM depth on {what} (per-frame median scaling)"),
    };
    let mut md = suite_markdown(&result, &title);
    if cfg.mode == Mode::Sfm {
        md.push_str("Intrinsics error (mean |predicted − true|, pixels):\n\n| network | test set | fx | fy | cx | cy |\n|---|---|---:|---:|---:|---:|\n");
        // Before and after: the run's own initialisation, then the trained networks.
        let fresh = Learner::initial(cfg, learners[0].1.device())?;
        let mut all: Vec<(&str, &Learner)> = vec![("untrained", &fresh)];
        all.extend_from_slice(learners);
        for (name, l) in &all {
            for s in &sets {
                if let Some(e) = coudepth::eval::intrinsics_error(l, &s.samples)? {
                    md.push_str(&format!("| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} |\n", s.group.name(), e[0], e[1], e[2], e[3]));
                }
            }
        }
        md.push_str("\nPredicted intrinsics per camera (mean; fractions of the image width / height; true in parentheses):\n\n| network | domain | fx/W | fy/H | cx/W | cy/H |\n|---|---|---:|---:|---:|---:|\n");
        for (name, l) in &all {
            for s in &sets {
                for (domain, p, t) in coudepth::eval::intrinsics_by_domain(l, &s.samples)? {
                    let cells: Vec<String> = (0..4).map(|i| format!("{:.3} ({:.3})", p[i], t[i])).collect();
                    md.push_str(&format!("| {name} | {domain} | {} |\n", cells.join(" | ")));
                }
            }
        }
        md.push('\n');
    }
    std::fs::write(out.join("metrics.md"), &md)?;
    std::fs::write(out.join("metrics.json"), serde_json::to_string_pretty(&result)?)?;
    // Qualitative: a few frames per set — image, GT, prediction of each learner.
    let left = cfg.eval.stereo_left_gt;
    let mut rows = Vec::new();
    for s in &sets {
        let n = s.samples.len();
        for i in [0, n / 3, 2 * n / 3] {
            let Some(x) = s.samples.get(i) else { continue };
            let Some(gt) = x.gt(left) else { continue };
            let mut preds = Vec::new();
            for (_, l) in learners {
                let p = l.predict_depth(x, left)?;
                preds.push(if cfg.mode == Mode::Sfm { coudepth::eval::median_scaled(&p, gt) } else { p });
            }
            rows.push((x.image(left).clone(), gt.clone(), preds));
        }
    }
    io::save_rgb(&coudepth::report::qualitative(&rows), &out.join("qualitative.png"))?;
    Ok(md)
}

/// `WxH`, both multiples of 32 (the networks' stride).
fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s.split_once(['x', 'X']).with_context(|| format!("--size '{s}': expected WxH"))?;
    let (w, h): (u32, u32) = (
        w.trim().parse().with_context(|| format!("--size '{s}': width"))?,
        h.trim().parse().with_context(|| format!("--size '{s}': height"))?,
    );
    let min = coudepth::model::MIN_INPUT_SIDE;
    if w < min || h < min || w % 32 != 0 || h % 32 != 0 {
        bail!("--size '{s}': width and height must be multiples of 32, at least {min}");
    }
    Ok((w, h))
}

fn real_frames(a: &Args) -> Result<()> {
    use coudepth::eval::realframes::{PairErrors, RgbdCamera, RgbdSequence, adapt_on_frames, no_motion_error, predicted_error};
    let learner = match &a.run {
        Some(run) => Some(load_run(run, &a.cfg)?),
        None => None,
    };
    let sfm = match &learner {
        Some((cfg, Learner::Sfm(l))) => Some((l, cfg.data.width, cfg.data.height)),
        Some(_) => bail!("the real-frame check needs an SfM run (--mode sfm)"),
        None => None,
    };
    let root = a.root.clone().ok_or_else(|| anyhow::anyhow!("--root DIR is required"))?;
    // The frames and the errors that need no network: RGB-D sequences with their ground truth,
    // or the plain ordered frames of kitti-frames.
    let (frames, mut rows) = match a.dataset {
        EvalDataset::Kinect | EvalDataset::Iclnuim => {
            let cam = if a.dataset == EvalDataset::Kinect { RgbdCamera::KINECT } else { RgbdCamera::ICL_NUIM };
            let seq = RgbdSequence::load(&root, &cam)?;
            let rows = seq.pair_errors(None)?;
            (seq.color, rows)
        }
        _ => {
            let frames: Vec<_> = (1..=5).map(|i| io::load_rgb(&root.join(format!("ch8_{i:06}.png")))).collect::<Result<_, _>>()?;
            let rows = (0..frames.len() - 1)
                .map(|i| PairErrors {
                    pair: format!("{}->{}", i + 2, i + 1),
                    gt: None,
                    no_motion: no_motion_error(&frames[i], &frames[i + 1]),
                    predicted: None,
                    no_motion_at_input: None,
                    gt_coverage: None,
                })
                .collect();
            (frames, rows)
        }
    };
    let steps = a.adapt_steps.unwrap_or(0);
    if steps > 0 && sfm.is_none() {
        bail!("--adapt-steps on real frames adapts an SfM run's networks: give --run SFM_RUN");
    }
    // Predicted errors: the pre-trained networks, then (with --adapt-steps) the adapted ones.
    // The predicted warps are measured at the network's input size, where resizing has smoothed
    // the frames: no motion is compared at that size too (`still`), with or without adapting.
    let mut still: Vec<f64> = Vec::new();
    // (errors after adapting, loss before, after).
    let mut adapted: Option<(Vec<f64>, f64, f64)> = None;
    if let (Some((l, w, h)), Some((cfg, _))) = (sfm, &learner) {
        for (i, r) in rows.iter_mut().enumerate() {
            r.predicted = Some(predicted_error(l, &frames[i], &frames[i + 1], w, h)?);
            let s = no_motion_error(&frames[i].resized(w, h), &frames[i + 1].resized(w, h));
            r.no_motion_at_input = Some(s);
            still.push(s);
        }
        if steps > 0 {
            let (before, after) = adapt_on_frames(l, &frames, (w, h), steps, cfg.online.lr, cfg.loss.sfm_smooth_online)?;
            let errs = (0..rows.len()).map(|i| predicted_error(l, &frames[i], &frames[i + 1], w, h)).collect::<Result<Vec<_>, _>>()?;
            adapted = Some((errs, before, after));
        }
    }
    println!("Photometric error of warping frame j into frame i (mean |I_i - warp(I_j)|, 0..255), {}:", a.dataset.name());
    let f = |x: Option<f64>| x.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into());
    let better = |v: &dyn Fn(usize) -> Option<f64>| (0..still.len()).filter(|&i| v(i).is_some_and(|p| p < still[i])).count();
    match (sfm, &adapted) {
        (None, _) => {
            println!("| pair | GT depth + pose | coverage | no motion |");
            println!("|---|---:|---:|---:|");
            for r in &rows {
                println!("| {} | {} | {} | {:.2} |", r.pair, f(r.gt), f(r.gt_coverage), r.no_motion);
            }
        }
        (Some((_, w, h)), None) => {
            println!("| pair | GT depth + pose | coverage | no motion | no motion at {w}x{h} | predicted depth + pose + K at {w}x{h} |");
            println!("|---|---:|---:|---:|---:|---:|");
            for (r, s) in rows.iter().zip(&still) {
                println!("| {} | {} | {} | {:.2} | {s:.2} | {} |", r.pair, f(r.gt), f(r.gt_coverage), r.no_motion, f(r.predicted));
            }
            println!("better than no motion at {w}x{h}: {} of {} pairs", better(&|i| rows[i].predicted), rows.len());
        }
        (Some((_, w, h)), Some((errs, before, after))) => {
            println!(
                "| pair | GT depth + pose | coverage | no motion | no motion at {w}x{h} | predicted depth + pose + K at {w}x{h} | after {steps} online steps on these frames |"
            );
            println!("|---|---:|---:|---:|---:|---:|---:|");
            for ((r, e), s) in rows.iter().zip(errs).zip(&still) {
                println!("| {} | {} | {} | {:.2} | {s:.2} | {} | {e:.2} |", r.pair, f(r.gt), f(r.gt_coverage), r.no_motion, f(r.predicted));
            }
            println!(
                "better than no motion at {w}x{h}: {} of {} pairs before, {} after; SfM loss on the pairs {before:.4} -> {after:.4}",
                better(&|i| rows[i].predicted),
                rows.len(),
                better(&|i| Some(errs[i])),
            );
        }
    }
    if let Some(out) = &a.out {
        mkdir(out)?;
        std::fs::write(out.join(format!("{}.json", a.dataset.name())), serde_json::to_string_pretty(&rows)?)?;
        if let Some((errs, before, after)) = &adapted {
            let v = serde_json::json!({ "steps": steps, "predicted_after": errs, "loss_before": before, "loss_after": after });
            std::fs::write(out.join(format!("{}_adapted.json", a.dataset.name())), serde_json::to_string_pretty(&v)?)?;
        }
    }
    Ok(())
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    if a.adapt_every.is_some() && !matches!(a.dataset, EvalDataset::Middlebury | EvalDataset::Kitti2015) {
        bail!(
            "--adapt-every measures a stereo benchmark's adaptation (--dataset middlebury or kitti2015), not --dataset {}",
            a.dataset.name()
        );
    }
    if a.adapt_steps.is_some() && matches!(a.dataset, EvalDataset::Synthetic | EvalDataset::Kitti | EvalDataset::Vkitti | EvalDataset::Nyu)
    {
        bail!(
            "--adapt-steps adapts on a stereo benchmark's pairs or on real frames (--dataset middlebury, kitti2015, kinect, iclnuim, kitti-frames); --dataset {} scores the run's networks as they are (`coudepth online` learns on a stream)",
            a.dataset.name()
        );
    }
    if matches!(a.dataset, EvalDataset::Kinect | EvalDataset::Iclnuim | EvalDataset::KittiFrames) {
        return real_frames(&a);
    }
    let Some(run) = &a.run else { bail!("--run RUN_DIR is required (a directory written by coudepth pretrain)") };
    let (mut cfg, learner) = load_run(run, &a.cfg)?;
    match a.dataset {
        EvalDataset::Kitti | EvalDataset::Vkitti | EvalDataset::Nyu => {
            let Some(root) = &a.root else { bail!("--dataset {} needs --root DATASET_ROOT", a.dataset.name()) };
            let d = match a.dataset {
                EvalDataset::Vkitti => RealDataset::Vkitti,
                EvalDataset::Nyu => RealDataset::Nyu,
                _ => RealDataset::Kitti,
            };
            let g = crate::common::use_real_dataset(&mut cfg, d, root);
            let out = a.out.clone().unwrap_or_else(|| run.join("eval").join(a.dataset.name()));
            let md = evaluate_into(&cfg, &[("pretrained", &learner)], &[g], a.baselines, &out)?;
            println!("{md}");
            println!("wrote {}", out.display());
        }
        EvalDataset::Synthetic => {
            let groups: Vec<Group> = if a.groups.is_empty() { vec![cfg.data.online_group, cfg.data.other_group] } else { a.groups.clone() };
            let out = a.out.clone().unwrap_or_else(|| run.join("eval"));
            let md = evaluate_into(&cfg, &[("pretrained", &learner)], &groups, a.baselines, &out)?;
            println!("{md}");
            println!("wrote {}", out.display());
        }
        EvalDataset::Middlebury | EvalDataset::Kitti2015 => {
            let root = match (&a.root, a.dataset) {
                (Some(r), _) => r.clone(),
                (None, EvalDataset::Middlebury) => PathBuf::from("../shared/data/middlebury2006_aloe"),
                (None, _) => bail!("--dataset kitti2015 needs --root (the folder holding image_2/ or training/)"),
            };
            let pairs = coudepth::eval::stereo_benchmark::load(&root, a.pairs)?;
            let Learner::Stereo(learner) = &learner else { bail!("the stereo benchmarks need a stereo run") };
            let (nw, nh) = (pairs[0].left.width, pairs[0].left.height);
            let (w, h) = match &a.size {
                Some(s) => parse_size(s)?,
                None => default_size(nw, nh),
            };
            let r = adapt_and_measure(
                learner,
                &pairs,
                h,
                w,
                a.adapt_steps.unwrap_or(200),
                cfg.pretrain.lr,
                cfg.pretrain.lr_schedule,
                a.adapt_every,
            )?;
            println!("{}, left disparity at {nw}x{nh} (network input {w}x{h}, {} pair(s)):", r.benchmark, r.pairs);
            println!("| | EPE px | bad-1 | bad-2 | bad-3 | D1 | stereo loss |");
            println!("|---|---:|---:|---:|---:|---:|---:|");
            let mut rows = vec![("no adaptation".to_string(), r.before, r.loss_before)];
            if r.progress.is_empty() {
                rows.push((format!("after {} steps", r.steps), r.after, r.loss_after));
            }
            rows.extend(r.progress.iter().map(|p| (format!("after {} steps", p.steps), p.errors, p.loss)));
            for (what, e, l) in rows {
                println!("| {what} | {:.2} | {:.3} | {:.3} | {:.3} | {:.3} | {l:.4} |", e.epe, e.bad1, e.bad2, e.bad3, e.d1);
            }
            if let Some(out) = &a.out {
                mkdir(out)?;
                std::fs::write(out.join(format!("{}.json", a.dataset.name())), serde_json::to_string_pretty(&r)?)?;
            }
        }
        EvalDataset::Kinect | EvalDataset::Iclnuim | EvalDataset::KittiFrames => return real_frames(&a),
    }
    Ok(())
}
