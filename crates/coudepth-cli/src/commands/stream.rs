//! `coudepth stream`: learn while deployed, from a folder of frames, a synthetic-world sequence
//! or raw frames on standard input; depth out for every frame; the learner's state persists in
//! `--state DIR` (saved periodically, on SIGINT/SIGTERM/SIGHUP and at the end; a restart continues).

use crate::commands::online::prepare;
use crate::common::{ConfigArgs, config_of_run};
use anyhow::{Context, Result, bail};
use coudepth::data::splits::Split;
use coudepth::data::stream::{RawFormat, open_source};
use coudepth::deploy::{Outputs, check_state, run_stream};
use coudepth::train::online::{OnlineSession, SampleSet};
use coudepth::train::pretrain::SyntheticSet;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Which depth images `--out` gets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Format {
    /// 16-bit depth PNGs (value = depth · 256).
    Png16,
    /// Colour-mapped depth PNGs.
    Color,
    /// Both.
    Both,
}

/// The replay source besides the stored hard samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ReplaySet {
    /// The pre-training split of the --from run, rendered on demand.
    Synthetic,
    /// None: stored samples only.
    None,
}

/// Arguments of `coudepth stream`.
#[derive(clap::Args)]
pub struct Args {
    /// The run to start from (a pre-training or online run folder: its config.toml and checkpoint/).
    #[arg(long)]
    from: PathBuf,
    /// The learner's persistent state folder (created, or continued).
    #[arg(long)]
    state: PathBuf,
    /// SOURCE: a folder of images (`left/` + `right/` for stereo), `synthetic:DOMAIN[:SEED[:FRAMES]]`,
    /// or `-` for raw frames on standard input (see --raw-size).
    #[arg(long, required_unless_present = "check")]
    input: Option<String>,
    /// stereo or sfm (must match the run in --from).
    #[arg(long)]
    mode: Option<coudepth::Mode>,
    /// ft, comoda, reg, rep or prop (overrides online.method).
    #[arg(long)]
    method: Option<coudepth::config::Method>,
    /// every, latest, infer-only or async (overrides stream.policy). `async` infers every frame on
    /// its own thread from the latest published weights while the learner trains meanwhile: for a
    /// camera whose frames must all get depth at its rate.
    #[arg(long)]
    policy: Option<coudepth::config::Policy>,
    /// Pace the source at this many frames per second (overrides stream.fps; 0 = unpaced).
    #[arg(long)]
    fps: Option<f64>,
    /// Save the learner every this many learning steps (overrides stream.save_every).
    #[arg(long)]
    save_every: Option<usize>,
    /// Folder for depth outputs (`depth/NNNNNN.png` 16-bit, value = depth·256; `color/NNNNNN.png`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Which outputs to write into --out: png16, color or both.
    #[arg(long, value_enum, default_value_t = Format::Both)]
    format: Format,
    /// Also write raw depth to standard output: per frame H·W little-endian f32 (network size).
    #[arg(long)]
    stdout: bool,
    /// Frame size of raw input on standard input, WxH.
    #[arg(long)]
    raw_size: Option<String>,
    /// Pixel format of raw input: rgb24 or rgbf32 (f32 in [0, 1]).
    #[arg(long, value_enum, default_value_t = RawFormat::Rgb24)]
    raw_format: RawFormat,
    /// Intrinsics file: `fx fy cx cy [baseline]` or a 3×3 K [+ baseline], at the source's size.
    #[arg(long)]
    intrinsics: Option<PathBuf>,
    /// Stop after reading this many items in this run.
    #[arg(long)]
    frames: Option<u64>,
    /// Replay source besides the stored hard samples: `synthetic` (the pre-training split of the
    /// --from run, rendered on demand) or `none`.
    #[arg(long, value_enum, default_value_t = ReplaySet::Synthetic)]
    replay_set: ReplaySet,
    /// Only verify the state folder (checkpoint, tensors, replay checksums) and print it.
    #[arg(long)]
    check: bool,
    #[command(flatten)]
    cfg: ConfigArgs,
}

/// Smallest raw frame side: the networks downsample by 32.
const MIN_RAW_SIDE: u32 = 32;
/// Largest raw frame side (a 16k camera); beyond, a typo, not a camera.
const MAX_RAW_SIDE: u32 = 16384;

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s.split_once(['x', 'X']).with_context(|| format!("--raw-size '{s}': expected WxH"))?;
    let (w, h): (u32, u32) = (
        w.trim().parse().with_context(|| format!("--raw-size '{s}': width"))?,
        h.trim().parse().with_context(|| format!("--raw-size '{s}': height"))?,
    );
    for (what, v) in [("width", w), ("height", h)] {
        if !(MIN_RAW_SIDE..=MAX_RAW_SIDE).contains(&v) {
            bail!("--raw-size '{s}': {what} {v} is outside {MIN_RAW_SIDE}..={MAX_RAW_SIDE} pixels");
        }
    }
    Ok((w, h))
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    if a.check {
        let r = check_state(&a.state).with_context(|| format!("checking {}", a.state.display()))?;
        println!("{}", serde_json::to_string_pretty(&r)?);
        if r.fresh {
            eprintln!("{}: no state saved yet; a start begins from the --from run", a.state.display());
        }
        for (file, why) in &r.replay_unusable {
            eprintln!("replay sample {file} is unusable and will be dropped by the learner: {why}");
        }
        return Ok(());
    }
    let mut cfg = config_of_run(&a.from, &a.cfg)?;
    crate::common::check_mode(&a.from, &cfg, a.mode)?;
    if let Some(m) = a.method {
        cfg.online.method = m;
    }
    if let Some(p) = a.policy {
        cfg.stream.policy = p;
    }
    for (key, v) in [("stream.fps", a.fps.map(|x| x.to_string())), ("stream.save_every", a.save_every.map(|x| x.to_string()))] {
        if let Some(v) = v {
            cfg.set(&format!("{key}={v}"))?;
        }
    }
    let stereo = cfg.mode == coudepth::Mode::Stereo;
    let raw = match &a.raw_size {
        Some(s) => {
            let (w, h) = parse_size(s)?;
            Some((w, h, a.raw_format))
        }
        None => None,
    };
    let input = a.input.clone().unwrap_or_default();
    let source = open_source(&input, stereo, cfg.data.width, cfg.data.height, raw, a.intrinsics.as_deref())
        .with_context(|| format!("opening --input {input}"))?;
    let replay: Box<dyn SampleSet> = match a.replay_set {
        ReplaySet::Synthetic => {
            let mut groups = vec![cfg.data.online_group];
            if !groups.contains(&cfg.data.other_group) {
                groups.push(cfg.data.other_group);
            }
            Box::new(SyntheticSet::new(&cfg, &groups, Split::Pretrain))
        }
        ReplaySet::None => Box::new(Vec::new()),
    };
    let p = prepare(cfg.clone(), &a.from, replay.as_ref())?;
    let mut session = OnlineSession::open(&cfg, p.learner, replay.as_ref(), p.tracker_init, &a.state)?;
    if session.resumed() {
        eprintln!("continuing the state in {} (step {})", a.state.display(), session.state.step);
    }
    let (png16, color) = match a.format {
        Format::Both => (true, true),
        Format::Png16 => (true, false),
        Format::Color => (false, true),
    };
    let mut outputs = Outputs {
        dir: a.out.clone(),
        png16,
        color,
        raw: if a.stdout { Some(Box::new(std::io::BufWriter::new(std::io::stdout()))) } else { None },
    };
    let stop = Arc::new(AtomicBool::new(false));
    // SIGHUP (the terminal or the ssh session went away) saves like SIGTERM.
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGHUP] {
        // A second signal while saving ends the process at once.
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    let tty = std::io::stderr().is_terminal();
    let summary = run_stream(&cfg, &mut session, source, &mut outputs, &stop, a.frames, &mut |live| {
        if tty {
            eprint!("\r{}   ", live.line());
        } else {
            eprintln!("{}", live.line());
        }
    })?;
    if tty {
        eprintln!();
    }
    let c = &summary.counters;
    let text = format!(
        "stream ({}, {}): {} {} in {:.1} s — input {:.2} fps, inference {:.2} fps (median {:.1} ms; latency p50 {:.1} ms, p99 {:.1} ms), learning {:.2} fps (median {:.1} ms{}); \
         totals: {} handled, {} inferred, {} learning steps, {} not learned, {} dropped, {} skipped, {} refused, {} rollbacks, {} with one depth; \
         replay {} frames; state in {}",
        cfg.online.method,
        cfg.stream.policy,
        if summary.interrupted { "interrupted (state saved)" } else { "finished" },
        input,
        summary.wall_s,
        summary.input_fps,
        summary.infer_fps,
        summary.infer_ms,
        summary.latency_p50_ms,
        summary.latency_p99_ms,
        summary.learn_fps,
        summary.learn_ms,
        if summary.published > 0 { format!(", {} weight publications", summary.published) } else { String::new() },
        c.handled,
        c.inferred,
        c.learned,
        c.not_learned,
        c.dropped,
        c.skipped_frames,
        c.refused_updates,
        c.rollbacks,
        c.one_depth_frames,
        session.store.len(),
        a.state.display()
    );
    if a.stdout {
        eprintln!("{text}")
    } else {
        println!("{text}")
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_size;

    #[test]
    fn raw_sizes_outside_what_a_network_can_take_are_refused() {
        assert_eq!(parse_size("320x256").unwrap(), (320, 256));
        for bad in ["1x1", "31x64", "64x0", "100000x64", "64", "ax64"] {
            assert!(parse_size(bad).is_err(), "{bad} accepted");
        }
    }
}
