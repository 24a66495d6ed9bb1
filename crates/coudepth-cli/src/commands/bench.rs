//! `coudepth bench`: timings after warm-up (median and spread over repeats) of the synthetic
//! renderer, the stereo training step (forward + backward + Adam) and inference, at the `tiny`
//! and `paper` presets. Prints a table and writes JSON.

use crate::common::Preset;
use anyhow::{Context, Result};
use coudepth::Config;
use coudepth::config::{Contention, Mode, Network, Precision};
use coudepth::continual::LossTracker;
use coudepth::data::Sample;
use coudepth::data::synthetic::{Domain, SceneKind, Sequence};
use coudepth::data::tensor;
use coudepth::device::ThreadGovernor;
use coudepth::train::step::ContinualStep;
use coudepth::train::{Adam, Learner, StereoLearner};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `coudepth bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Presets to time (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "tiny,paper")]
    presets: Vec<Preset>,
    /// Convolution precisions to time (comma-separated: auto, fp32, bf16, bf16-forced; bf16 is
    /// skipped on CPUs without native bf16).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "fp32")]
    precisions: Vec<Precision>,
    /// Networks to time (comma-separated: resnet18 = the proposed one, diffnet = the paper's
    /// comparison network).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "resnet18")]
    networks: Vec<Network>,
    /// Time at this network input size instead of the presets' own (`WIDTHxHEIGHT`, multiples
    /// of 32, e.g. `192x128`), to see a camera's resolution or where bf16 starts to pay.
    #[arg(long, value_parser = parse_size)]
    size: Option<(u32, u32)>,
    /// Override a config key of every timed preset, as `run` and `pretrain` take it and checked
    /// the same way (repeatable), e.g. `--set "model.stereo_input='correlation'"` to time the
    /// demo's stereo network; applied after `--size` and before `--precisions` and `--networks`
    /// (which set `model.precision` and `model.network`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Skip the renderer timings.
    #[arg(long)]
    no_render: bool,
    /// Timed repeats per measurement (after 2 warm-up runs).
    #[arg(long, default_value_t = 10)]
    reps: usize,
    /// libtorch CPU threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Device (cpu, cuda, cuda:N).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Write the results as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Compare the Prop. stereo online step (paper preset) with the PyTorch reference
    /// (bench/reference/reference.py) in this run: same weights and input, same loss checked,
    /// fp32 and bf16, runs alternated, each side in its own process (step time, peak RSS).
    #[arg(long)]
    against_reference: bool,
    /// Python with torch for the reference (`make bench-reference` creates it).
    #[arg(long, default_value = "bench/reference/.venv/bin/python")]
    python: PathBuf,
    /// The reference script.
    #[arg(long, default_value = "bench/reference/reference.py")]
    reference: PathBuf,
    /// Alternating rounds of the comparison.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Internal: time the coudepth side of the comparison in this process.
    #[arg(long, hide = true)]
    worker: Option<PathBuf>,
    /// Where the time of the stereo and SfM online steps goes (the chosen presets and
    /// precisions): forward, warp, loss, backward, optimiser, regulariser + tracker, each the
    /// difference of nested cumulative timings (medians over `--reps`).
    #[arg(long)]
    profile: bool,
    /// Time the Prop. stereo and SfM online steps (the chosen presets, fp32) alone and beside a
    /// competing busy process (a libtorch matmul loop on every core), with
    /// `runtime.under_contention` = keep and = fewer-threads; alternated rounds.
    #[arg(long)]
    contention: bool,
    /// Internal: keep the CPU busy for this many seconds with a libtorch matmul loop (the
    /// competing process of `--contention`).
    #[arg(long, hide = true)]
    burn: Option<f64>,
    /// Modes compared with the reference (comma-separated: stereo, sfm).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "stereo,sfm")]
    modes: Vec<Mode>,
    /// `coudepth stream`'s policies on a rendered city recording paced like a camera (`--fps`,
    /// `--frames`), stereo Prop. (the chosen presets, untrained networks: the timings do not
    /// depend on the weights): infer-only (a bare inference), latest, async with the learner at
    /// inference's priority, and async at the default `stream.learner_priority`; frames with
    /// depth, drops, latency p50 / p99, learning steps/s, medians over alternated `--rounds`.
    #[arg(long)]
    stream: bool,
    /// `--stream`: the camera's rate, frames per second.
    #[arg(long, default_value_t = 5.0)]
    fps: f64,
    /// `--stream`: frames of the recording.
    #[arg(long, default_value_t = 100)]
    frames: usize,
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let bad = || format!("'{s}': expected WIDTHxHEIGHT in pixels, multiples of 32 (e.g. 192x128)");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?);
    if w == 0 || h == 0 || w % 32 != 0 || h % 32 != 0 {
        return Err(bad());
    }
    Ok((w, h))
}

/// `preset` at `--size` when given, with the `--set` overrides.
fn sized(preset: &str, a: &Args) -> Result<Config> {
    let mut cfg = Config::preset(preset)?;
    if let Some((w, h)) = a.size {
        (cfg.data.width, cfg.data.height) = (w, h);
    }
    for o in &a.overrides {
        cfg.set(o).with_context(|| format!("--set {o}"))?;
    }
    Ok(cfg)
}

/// The coudepth side of `--against-reference`: the Prop. online step on the paper preset from
/// the weights and input in `dir`; prints one JSON line (loss of the first forward, step times,
/// peak RSS of this process).
fn worker(dir: &std::path::Path, precision: Precision, steps: usize, mode: Mode) -> Result<()> {
    let mut cfg = Config::paper();
    cfg.model.precision = precision;
    cfg.mode = mode;
    let mut learner = Learner::new(&cfg, tch::Device::Cpu)?;
    learner.vs_mut().load(dir.join("weights.safetensors"))?;
    let sample = reference_sample(&cfg)?;
    let mut step = ContinualStep::new(&learner, &cfg.online, true);
    let mut tracker = LossTracker::new(0.2, 0.01, 0.1, false);
    let mut times = Vec::new();
    let mut first = None;
    for i in 0..steps + 2 {
        let t = Instant::now();
        let (lv, _, _) = step.run(&learner, &[&sample], cfg.loss.sfm_smooth_online, &mut tracker)?;
        first.get_or_insert(lv);
        if i >= 2 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    println!(
        "{}",
        json!({"loss0": first, "median_ms": times[times.len() / 2], "min_ms": times[0], "max_ms": times[times.len() - 1], "peak_rss_mib": peak_rss_mb()})
    );
    Ok(())
}

/// The sample both sides of the comparison train on (a stereo pair, or frames (1, 3) of a
/// video), at the config's resolution.
fn reference_sample(cfg: &Config) -> Result<Sample> {
    let (h, w) = (cfg.data.height, cfg.data.width);
    let seq = Sequence::new(Domain::parse("city")?, 1, 6);
    Ok(match cfg.mode {
        coudepth::Mode::Stereo => Sample::Stereo(seq.stereo(1, w, h)),
        coudepth::Mode::Sfm => Sample::Video(seq.video_pair(1, 3, w, h)),
    })
}

fn child_json(cmd: &mut std::process::Command) -> Result<serde_json::Value> {
    let o = cmd.output()?;
    if !o.status.success() {
        anyhow::bail!("{:?} failed:\n{}", cmd, String::from_utf8_lossy(&o.stderr));
    }
    let text = String::from_utf8_lossy(&o.stdout);
    let line = text.lines().last().unwrap_or("");
    Ok(serde_json::from_str(line)?)
}

fn against_reference(a: &Args) -> Result<()> {
    if !a.python.exists() {
        anyhow::bail!("{} not found: run `make bench-reference` (a venv with torch==2.13.0 for the reference)", a.python.display());
    }
    let mut all = serde_json::Map::new();
    for &mode in &a.modes {
        all.insert(mode.to_string(), compare_mode(a, mode)?);
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&all)?)?;
    }
    Ok(())
}

fn compare_mode(a: &Args, mode: Mode) -> Result<serde_json::Value> {
    let dir = tempfile::tempdir()?;
    let mut cfg = Config::paper();
    cfg.mode = mode;
    let (h, w) = (cfg.data.height, cfg.data.width);
    coudepth::rng::seed_torch(0);
    let learner = Learner::new(&cfg, tch::Device::Cpu)?;
    learner.vs().save(dir.path().join("weights.safetensors"))?;
    let (fa, fb) = match reference_sample(&cfg)? {
        Sample::Stereo(s) => (s.left, s.right),
        Sample::Video(v) => (v.t, v.t1),
    };
    let l = tensor::batch(&[&fa], tch::Device::Cpu)?;
    let r = tensor::batch(&[&fb], tch::Device::Cpu)?;
    tch::Tensor::write_safetensors(&[("left", &l), ("right", &r)], dir.path().join("inputs.safetensors"))?;
    let exe = std::env::current_exe()?;
    let steps = a.reps.max(3).to_string();
    let threads = if a.threads == 0 { "2".to_string() } else { a.threads.to_string() };
    let mut rows: std::collections::BTreeMap<String, Vec<serde_json::Value>> = Default::default();
    // bf16 where the CPU has it: elsewhere coudepth refuses it and autocast emulates it.
    let native = coudepth::device::this_cpu().native_bf16();
    if !native {
        println!("bf16 rows skipped: no native bf16 on {}", coudepth::device::this_cpu().line());
    }
    let variants: &[bool] = if native { &[false, true] } else { &[false] };
    for round in 0..a.rounds.max(1) {
        for &bf16 in variants {
            let mut py = std::process::Command::new(&a.python);
            py.arg(&a.reference)
                .args(["--weights", &dir.path().join("weights.safetensors").display().to_string()])
                .args(["--inputs", &dir.path().join("inputs.safetensors").display().to_string()])
                .args(["--steps", &steps, "--threads", &threads, "--mode", mode.name()]);
            if bf16 {
                py.arg("--bf16");
            }
            let p = child_json(&mut py)?;
            let prec = if bf16 { "bf16" } else { "fp32" };
            let mut me = std::process::Command::new(&exe);
            me.args([
                "bench",
                "--worker",
                &dir.path().display().to_string(),
                "--precisions",
                prec,
                "--reps",
                &steps,
                "--threads",
                &threads,
            ])
            .args(["--modes", mode.name()]);
            let c = child_json(&mut me)?;
            eprintln!(
                "{mode} round {round} {prec}: reference {:.1} ms, coudepth {:.1} ms",
                p["median_ms"].as_f64().unwrap_or(f64::NAN),
                c["median_ms"].as_f64().unwrap_or(f64::NAN)
            );
            rows.entry(format!("reference {prec}")).or_default().push(p);
            rows.entry(format!("coudepth {prec}")).or_default().push(c);
        }
    }
    let med = |k: &str, f: &str| -> f64 {
        let mut v: Vec<f64> = rows.get(k).map(|r| r.iter().filter_map(|x| x[f].as_f64()).collect()).unwrap_or_default();
        v.sort_by(|a, b| a.total_cmp(b));
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let loss_ref = med("reference fp32", "loss0");
    let loss_me = med("coudepth fp32", "loss0");
    println!(
        "\n{mode} online step, paper preset ({h}x{w}), batch 1, {threads} threads, CPU; medians over {} alternated rounds",
        a.rounds.max(1)
    );
    println!(
        "(coudepth: the Prop. step — loss, backward, regulariser, Adam, tracker; reference: plain PyTorch fp32 / bf16-autocast step with Adam)\n"
    );
    println!("| | step ms | peak RSS MiB | first loss |");
    println!("|---|---:|---:|---:|");
    for k in ["reference fp32", "reference bf16", "coudepth fp32", "coudepth bf16"].into_iter().filter(|k| rows.contains_key(*k)) {
        println!("| {k} | {:.1} | {:.0} | {:.6} |", med(k, "median_ms"), med(k, "peak_rss_mib"), med(k, "loss0"));
    }
    let rel = (loss_ref - loss_me).abs() / loss_ref.abs().max(1e-12);
    println!("\nsame graph: first-step loss reference {loss_ref:.6} vs coudepth {loss_me:.6} (relative difference {rel:.1e})");
    let pairs = [("coudepth fp32", "reference fp32"), ("coudepth bf16", "reference fp32"), ("coudepth bf16", "reference bf16")];
    for (mine, theirs) in pairs.into_iter().filter(|(m, t)| rows.contains_key(*m) && rows.contains_key(*t)) {
        println!("speed-up {mine} over {theirs}: {:.2}x", med(theirs, "median_ms") / med(mine, "median_ms"));
    }
    if rel > 1e-3 {
        anyhow::bail!("the {mode} reference computes a different loss ({loss_ref} vs {loss_me}): the graphs differ");
    }
    Ok(serde_json::to_value(&rows)?)
}

fn time<F: FnMut()>(reps: usize, mut f: F) -> Stat {
    for _ in 0..2 {
        f();
    }
    let mut v: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    spread(&mut v)
}

/// (median, min, max) of timings (sorts them); `v` must not be empty.
fn spread(v: &mut [f64]) -> Stat {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[0], v[v.len() - 1])
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM")).and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok()))
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

/// FT and Prop. online steps on one sample, alternated so that both see the same machine state:
/// (median, min, max) ms of each.
type Stat = (f64, f64, f64);
fn ft_vs_prop(reps: usize, learner: &Learner, s: &Sample, beta: f64, device: tch::Device) -> Result<(Stat, Stat)> {
    // The library's continual step (the one OnlineSession runs), with Prop.'s settings.
    let mut step = ContinualStep::new(learner, &Config::paper().online, true);
    let mut tracker = LossTracker::new(0.2, 0.01, 0.1, false);
    let mut ft_v = Vec::new();
    let mut prop_v = Vec::new();
    for i in 0..(reps.max(1) * 2 + 4) {
        for use_reg in [false, true] {
            let t = Instant::now();
            step.regularise = use_reg;
            step.run(learner, &[s], beta, &mut tracker)?;
            coudepth::device::synchronize(device);
            if i >= 4 {
                if use_reg { prop_v.push(t.elapsed().as_secs_f64() * 1e3) } else { ft_v.push(t.elapsed().as_secs_f64() * 1e3) }
            }
        }
    }
    Ok((spread(&mut ft_v), spread(&mut prop_v)))
}

/// A busy competitor: 512×512 matmuls on libtorch's threads until `secs` have passed or the
/// process that started it is gone (never an orphan burning the CPU).
fn burn(secs: f64) -> Result<()> {
    let t = Instant::now();
    let parent = std::os::unix::process::parent_id();
    let mut x = tch::Tensor::randn([512, 512], (tch::Kind::Float, tch::Device::Cpu)) / 23.0;
    while t.elapsed().as_secs_f64() < secs && std::os::unix::process::parent_id() == parent {
        x = x.matmul(&x).tanh();
    }
    let _ = x.double_value(&[0, 0]);
    Ok(())
}

/// `--profile`: each phase of one online step timed on its own inside the same step (libtorch's
/// CPU ops are synchronous; on CUDA each phase ends with a synchronize), medians over `--reps`
/// steps after 2 warm-up ones, next to the library's whole Prop. step (`ContinualStep`).
fn profile(a: &Args) -> Result<()> {
    let device = coudepth::device::parse_device(&a.device)?;
    let cpu = coudepth::device::CpuInfo::this_machine();
    println!("CPU: {}; libtorch threads {}; device {}", cpu.line(), tch::get_num_threads(), a.device);
    println!("each phase timed inside the same step; medians of {} steps after 2 warm-up ones\n", a.reps.max(1));
    let mut results = Vec::new();
    for p in &a.presets {
        for &precision in &a.precisions {
            let mut cfg = sized(p.name(), a)?;
            cfg.model.precision = precision;
            cfg.runtime.device = a.device.clone();
            let (h, w) = (cfg.data.height, cfg.data.width);
            let seq = Sequence::new(Domain::parse("city")?, 1, 6);
            for mode in [Mode::Stereo, Mode::Sfm] {
                cfg.mode = mode;
                coudepth::rng::seed_torch(0);
                let learner = Learner::new(&cfg, device)?;
                let mut opt = Adam::new(learner.vs(), 1e-4, 0.9, 0.99);
                let mut reg = coudepth::continual::Regularizer::new(learner.vs(), 1e-2);
                let (sample, beta) = match mode {
                    Mode::Stereo => (Sample::Stereo(seq.stereo(1, w, h)), 0.0),
                    Mode::Sfm => (Sample::Video(seq.video_pair(1, 3, w, h)), cfg.loss.sfm_smooth_online),
                };
                let names: &[&str] = match mode {
                    Mode::Stereo => &[
                        "batch assembly",
                        "forward (disparity network)",
                        "warp (right view from left)",
                        "loss (L1 + SSIM + smoothness)",
                        "backward",
                        "Adam (fused)",
                        "regulariser (fused with Adam, minus Adam)",
                    ],
                    Mode::Sfm => &[
                        "batch assembly",
                        "forward (depth x2, pose both ways)",
                        "warps and losses (both directions)",
                        "backward",
                        "Adam (fused)",
                        "regulariser (fused with Adam, minus Adam)",
                    ],
                };
                let mut phases: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
                for rep in 0..a.reps.max(1) + 2 {
                    let mut lap = Lap::new(device);
                    let mut v = Vec::with_capacity(names.len());
                    let (x, y) = match &sample {
                        Sample::Stereo(s) => (tensor::batch(&[&s.left], device)?, tensor::batch(&[&s.right], device)?),
                        Sample::Video(s) => (tensor::batch(&[&s.t], device)?, tensor::batch(&[&s.t1], device)?),
                    };
                    v.push(lap.next());
                    opt.zero_grad();
                    let total = match &learner {
                        Learner::Stereo(l) => {
                            let disp = l.disparity(&x, &y, true);
                            v.push(lap.next());
                            drop(coudepth::geometry::warp::reconstruct_right_from_left(&x, &disp));
                            let warp = lap.next();
                            v.push(warp);
                            // The loss warps again (inside its graph): its own time is the rest.
                            let loss = coudepth::loss::stereo::stereo_loss(&x, &y, &disp, &l.loss_cfg);
                            v.push(lap.next() - warp);
                            loss.total
                        }
                        Learner::Sfm(l) => {
                            let (dt, dt1) = (l.disparity(&x, true), l.disparity(&y, true));
                            let (t1_from_t, t_from_t1, k) = l.poses(&x, &y, true);
                            v.push(lap.next());
                            let c = &l.loss_cfg;
                            let loss = coudepth::loss::sfm::sfm_loss(
                                &x,
                                &y,
                                &dt,
                                &dt1,
                                &k,
                                &t1_from_t,
                                &t_from_t1,
                                c,
                                beta,
                                c.sfm_smooth_on_depth,
                                1.0,
                            );
                            v.push(lap.next());
                            loss.total
                        }
                    };
                    total.backward();
                    v.push(lap.next());
                    opt.step();
                    let adam = lap.next();
                    v.push(adam);
                    opt.step_with_penalty(&mut reg, 1e-2);
                    v.push(lap.next() - adam);
                    if rep >= 2 {
                        for (k, t) in v.into_iter().enumerate() {
                            phases[k].push(t);
                        }
                    }
                }
                let (_, prop) = ft_vs_prop(a.reps, &learner, &sample, beta, device)?;
                println!("{mode}, {} {precision}, {h}x{w}, batch 1", p.name());
                println!("| phase | median ms (min–max) | share of the sum |");
                println!("|---|---:|---:|");
                let meds: Vec<Stat> = phases.iter_mut().map(|v| spread(v)).collect();
                let sum: f64 = meds.iter().map(|m| m.0).sum();
                for (name, (med, lo, hi)) in names.iter().zip(&meds) {
                    println!("| {name} | {med:.1} ({lo:.1}–{hi:.1}) | {:.0} % |", 100.0 * med / sum);
                    results.push(json!({"preset": p.name(), "precision": precision.name(), "mode": mode.name(), "phase": name,
                        "median_ms": med, "min_ms": lo, "max_ms": hi}));
                }
                println!("| sum of the phases | {sum:.1} | |");
                if let Sample::Stereo(st) = &sample {
                    // The warp's own forward + backward (its backward is inside "backward"
                    // above): what a cheaper warp could save at most.
                    let left = tensor::batch(&[&st.left], device)?;
                    let disp =
                        (tch::Tensor::rand([1, 1, i64::from(h), i64::from(w)], (tch::Kind::Float, device)) * 0.1).set_requires_grad(true);
                    let t = time(a.reps, || {
                        coudepth::geometry::warp::reconstruct_right_from_left(&left, &disp).sum(tch::Kind::Float).backward();
                        coudepth::device::synchronize(device);
                    });
                    println!(
                        "| (of those: the warp's forward + backward alone) | {:.1} ({:.1}–{:.1}) | {:.0} % |",
                        t.0,
                        t.1,
                        t.2,
                        100.0 * t.0 / sum
                    );
                    results.push(json!({"preset": p.name(), "precision": precision.name(), "mode": mode.name(),
                        "phase": "warp forward + backward alone", "median_ms": t.0, "min_ms": t.1, "max_ms": t.2}));
                }
                println!("| the library's whole Prop. step (ContinualStep) | {:.1} ({:.1}–{:.1}) | |\n", prop.0, prop.1, prop.2);
                results.push(json!({"preset": p.name(), "precision": precision.name(), "mode": mode.name(), "phase": "whole Prop. step",
                    "median_ms": prop.0, "min_ms": prop.1, "max_ms": prop.2}));
            }
        }
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(())
}

/// Lap times of one step's phases: each [`Lap::next`] waits for the device and returns the ms
/// since the previous one.
struct Lap {
    device: tch::Device,
    last: Instant,
}

impl Lap {
    fn new(device: tch::Device) -> Lap {
        coudepth::device::synchronize(device);
        Lap { device, last: Instant::now() }
    }

    fn next(&mut self) -> f64 {
        coudepth::device::synchronize(self.device);
        let now = Instant::now();
        let ms = now.duration_since(self.last).as_secs_f64() * 1e3;
        self.last = now;
        ms
    }
}

/// Online steps of `learner` on `sample` (the Prop. continual step) under `policy`, after
/// warm-up steps that give the governor time to judge the load: the step times, ms.
fn governed_steps(learner: &Learner, sample: &Sample, beta: f64, steps: usize, policy: Contention) -> Result<Vec<f64>> {
    let requested = tch::get_num_threads();
    let mut step = ContinualStep::new(learner, &Config::paper().online, true);
    let mut tracker = LossTracker::new(0.2, 0.01, 0.1, false);
    let mut governor = ThreadGovernor::new(policy);
    let warm = Instant::now();
    let mut warm_steps = 0;
    // Two steps at least, and three governor windows (it changes after two agreeing ones).
    while warm_steps < 2 || warm.elapsed() < coudepth::device::GOVERNOR_WINDOW * 3 {
        governor.tick();
        step.run(learner, &[sample], beta, &mut tracker)?;
        warm_steps += 1;
    }
    let mut times = Vec::with_capacity(steps);
    for _ in 0..steps.max(1) {
        governor.tick();
        let t = Instant::now();
        step.run(learner, &[sample], beta, &mut tracker)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    tch::set_num_threads(requested);
    Ok(times)
}

/// `--contention`: each step alone, beside a busy competitor with the thread count kept, and
/// beside it with the governor; medians over alternated rounds and their ratio to alone.
fn contention(a: &Args) -> Result<()> {
    let cpu = coudepth::device::CpuInfo::this_machine();
    let threads = tch::get_num_threads();
    println!("CPU: {}; libtorch threads {threads}", cpu.line());
    println!(
        "competitor: another process running 512x512 libtorch matmuls on {} threads; {} rounds of {} steps, alternated\n",
        cpu.logical_cpus,
        a.rounds.max(1),
        a.reps.max(1)
    );
    println!("| step | preset | alone ms | contended, keep ms (x alone) | contended, fewer-threads ms (x alone) |");
    println!("|---|---|---:|---:|---:|");
    let exe = std::env::current_exe()?;
    let mut results = Vec::new();
    for p in &a.presets {
        let mut cfg = sized(p.name(), a)?;
        cfg.model.precision = Precision::Fp32;
        let (h, w) = (cfg.data.height, cfg.data.width);
        for mode in [Mode::Stereo, Mode::Sfm] {
            cfg.mode = mode;
            coudepth::rng::seed_torch(0);
            let learner = Learner::new(&cfg, tch::Device::Cpu)?;
            let seq = Sequence::new(Domain::parse("city")?, 1, 6);
            let (sample, beta) = match mode {
                Mode::Stereo => (Sample::Stereo(seq.stereo(1, w, h)), 0.0),
                Mode::Sfm => (Sample::Video(seq.video_pair(1, 3, w, h)), cfg.loss.sfm_smooth_online),
            };
            let mut all: [Vec<f64>; 3] = Default::default();
            for _ in 0..a.rounds.max(1) {
                all[0].extend(governed_steps(&learner, &sample, beta, a.reps, Contention::Keep)?);
                for (k, policy) in [(1, Contention::Keep), (2, Contention::FewerThreads)] {
                    let mut burner = std::process::Command::new(&exe)
                        .args(["bench", "--burn", "1800", "--threads", &cpu.logical_cpus.to_string()])
                        .stdout(std::process::Stdio::null())
                        .spawn()?;
                    std::thread::sleep(std::time::Duration::from_millis(300));
                    let r = governed_steps(&learner, &sample, beta, a.reps, policy);
                    burner.kill()?;
                    burner.wait()?;
                    all[k].extend(r?);
                }
            }
            let [mut alone, mut keep, mut fewer] = all;
            let (t0, t1, t2) = (spread(&mut alone).0, spread(&mut keep).0, spread(&mut fewer).0);
            println!(
                "| {mode} Prop. online step {h}x{w} | {} | {t0:.1} | {t1:.1} ({:.2}x) | {t2:.1} ({:.2}x) |",
                p.name(),
                t1 / t0,
                t2 / t0
            );
            results.push(json!({"mode": mode.name(), "preset": p.name(), "alone_ms": t0, "keep_ms": t1, "fewer_threads_ms": t2,
                "keep_ratio": t1 / t0, "fewer_threads_ratio": t2 / t0, "threads": threads, "cpu": cpu}));
        }
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(())
}

/// One `--stream` run: a fresh untrained stereo learner on `runtime.device` streams `seq` under
/// `cfg.stream`.
fn stream_once(cfg: &Config, seq: &std::path::Path, state: &std::path::Path) -> Result<coudepth::deploy::Summary> {
    coudepth::rng::seed_torch(0);
    let learner = Learner::new(cfg, coudepth::device::parse_device(&cfg.runtime.device)?)?;
    let none: Vec<Sample> = Vec::new();
    // No pre-training frames to calibrate the loss tracker on: it starts at a loss of 0.5
    // (variance 0.01), about an untrained network's, so the guard refuses no update.
    let mut session = coudepth::train::online::OnlineSession::open(cfg, learner, &none, (0.5, 0.01), state)?;
    let spec = seq.to_string_lossy();
    let source = coudepth::data::stream::open_source(&spec, true, cfg.data.width, cfg.data.height, None, None)?;
    let stop = std::sync::atomic::AtomicBool::new(false);
    let mut outputs = coudepth::deploy::Outputs::default();
    Ok(coudepth::deploy::run_stream(cfg, &mut session, source, &mut outputs, &stop, None, &mut |_| {})?)
}

/// `--stream`: the stream policies' latency and learning rate on a paced recording.
fn stream_latency(a: &Args) -> Result<()> {
    use coudepth::config::{LearnerPriority, Method, Policy};
    if !(a.fps > 0.0 && a.fps.is_finite()) || a.frames == 0 {
        anyhow::bail!("--stream needs --fps > 0 and --frames ≥ 1");
    }
    let cpu = coudepth::device::CpuInfo::this_machine();
    println!("CPU: {}; libtorch threads {}", cpu.line(), tch::get_num_threads());
    println!(
        "stereo Prop., a {}-frame city recording paced at {} fps, no replay set; medians over {} alternated round(s)\n",
        a.frames,
        a.fps,
        a.rounds.max(1)
    );
    println!(
        "| preset | policy | frames with depth | dropped | latency p50 / p99 ms | p99 ÷ bare inference | inference ms (median) | learning steps/s |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    let default_priority = coudepth::config::StreamConfig::default().learner_priority;
    let mut results = Vec::new();
    for p in &a.presets {
        let mut cfg = sized(p.name(), a)?;
        // The last row is async at the configured priority (`--set stream.learner_priority=…`).
        let chosen = cfg.stream.learner_priority;
        let runs = [
            (Policy::InferOnly, chosen, "infer-only (bare inference)".to_string()),
            (Policy::Latest, chosen, "latest".to_string()),
            (Policy::Async, LearnerPriority::Equal, "async, learner_priority = equal".to_string()),
            (
                Policy::Async,
                chosen,
                format!("async, learner_priority = {chosen}{}", if chosen == default_priority { " (default)" } else { "" }),
            ),
        ];
        cfg.mode = Mode::Stereo;
        cfg.online.method = Method::Prop;
        cfg.stream.fps = a.fps;
        // Both networks, the learner's and inference's, on `--device`.
        cfg.runtime.device = a.device.clone();
        let (w, h) = (cfg.data.width, cfg.data.height);
        let dir = tempfile::tempdir()?;
        let seq_dir = dir.path().join("seq");
        let seq = Sequence::new(Domain::parse("city")?, 1, a.frames);
        let meta = coudepth::data::folder::SequenceMeta::of_synthetic(&seq, w, h);
        let mut writer = coudepth::data::folder::FolderWriter::create(&seq_dir, meta)?;
        for i in 0..a.frames {
            writer.write(i, &seq.stereo(i, w, h), seq.world_from_left(i))?;
        }
        writer.finish()?;
        let mut all: Vec<Vec<coudepth::deploy::Summary>> = vec![Vec::new(); runs.len()];
        for round in 0..a.rounds.max(1) {
            for (k, (policy, priority, _)) in runs.iter().enumerate() {
                cfg.stream.policy = *policy;
                cfg.stream.learner_priority = *priority;
                let state = dir.path().join(format!("state-{round}-{k}"));
                all[k].push(stream_once(&cfg, &seq_dir, &state)?);
            }
        }
        let med_of = |sums: &[coudepth::deploy::Summary], f: &dyn Fn(&coudepth::deploy::Summary) -> f64| {
            let mut v: Vec<f64> = sums.iter().map(f).collect();
            coudepth::stats::median(&mut v)
        };
        // The first run is infer-only: its median inference is the bare one.
        let bare = med_of(&all[0], &|s| s.infer_ms);
        for ((_, _, label), sums) in runs.iter().zip(&all) {
            let med = |f: &dyn Fn(&coudepth::deploy::Summary) -> f64| med_of(sums, f);
            let inferred = med(&|s| s.counters.inferred as f64);
            let dropped = med(&|s| s.counters.dropped as f64);
            let (p50, p99) = (med(&|s| s.latency_p50_ms), med(&|s| s.latency_p99_ms));
            let (infer_ms, steps) = (med(&|s| s.infer_ms), med(&|s| s.learn_fps));
            println!(
                "| {} {h}x{w} | {label} | {inferred} / {} | {dropped} | {p50:.1} / {p99:.1} | {:.2} | {infer_ms:.1} | {steps:.2} |",
                p.name(),
                a.frames,
                p99 / bare
            );
            results.push(json!({"preset": p.name(), "policy": label, "fps": a.fps, "frames": a.frames, "inferred": inferred,
                "dropped": dropped, "latency_p50_ms": p50, "latency_p99_ms": p99, "p99_over_bare": p99 / bare, "infer_ms": infer_ms,
                "learn_steps_per_s": steps,
                "rounds": sums.len(), "cpu": cpu}));
        }
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(())
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    coudepth::device::set_threads(a.threads)?;
    if let Some(secs) = a.burn {
        return burn(secs);
    }
    if let Some(dir) = &a.worker {
        let precision = a.precisions.first().copied().unwrap_or(Precision::Fp32);
        return worker(dir, precision, a.reps.max(1), a.modes.first().copied().unwrap_or(Mode::Stereo));
    }
    if a.against_reference {
        return against_reference(&a);
    }
    if a.contention {
        return contention(&a);
    }
    if a.stream {
        return stream_latency(&a);
    }
    if a.profile {
        return profile(&a);
    }
    let device = coudepth::device::parse_device(&a.device)?;
    let mut results: Vec<serde_json::Value> = Vec::new();
    // Timings mean little without the machine: say which CPU and which of its features.
    let cpu = coudepth::device::CpuInfo::this_machine();
    println!("CPU: {}; libtorch threads {}", cpu.line(), tch::get_num_threads());
    if !cpu.native_bf16() && device == tch::Device::Cpu && a.precisions.contains(&Precision::Bf16) {
        println!(
            "note: bf16 rows skipped: this CPU has no native bf16 (avx512_bf16 / amx_bf16), where coudepth refuses `bf16` (libtorch would emulate it, ~18x slower); `--precisions bf16-forced` times it anyway"
        );
    }
    results.push(json!({"what": "cpu", "value": cpu}));
    println!("| what | preset | median ms | min ms | max ms | per second |");
    println!("|---|---|---:|---:|---:|---:|");
    let report = |results: &mut Vec<serde_json::Value>, what: &str, preset: &str, (med, lo, hi): (f64, f64, f64)| {
        println!("| {what} | {preset} | {med:.2} | {lo:.2} | {hi:.2} | {:.1} |", 1e3 / med);
        results.push(json!({"what": what, "preset": preset, "median_ms": med, "min_ms": lo, "max_ms": hi, "per_s": 1e3 / med}));
    };
    // Renderer: one 320×256 view with depth, single thread, per scene family.
    let kinds = if a.no_render { Vec::new() } else { vec![SceneKind::City, SceneKind::Highway, SceneKind::Rooms, SceneKind::Office] };
    for k in kinds {
        let seq = Sequence::new(Domain { kind: k, look: coudepth::data::synthetic::Look::Clear }, 1, 50);
        let mut i = 0;
        let t = time(a.reps, || {
            let _ = seq.render(i % 49, 0, 320, 256);
            i += 1;
        });
        report(&mut results, &format!("render 320x256 view+depth ({})", k.name()), "-", t);
    }
    let mut combos = Vec::new();
    for p in &a.presets {
        for n in &a.networks {
            for q in a.precisions.iter().filter(|&&q| q != Precision::Bf16 || cpu.native_bf16() || device != tch::Device::Cpu) {
                combos.push((p.name(), *n, *q));
            }
        }
    }
    for &(preset, network, precision) in &combos {
        let mut cfg = sized(preset, &a)?;
        cfg.runtime.device = a.device.clone();
        cfg.model.precision = precision;
        cfg.model.network = network;
        cfg.validate()?;
        let arith = if coudepth::model::resolved_bf16(&cfg, device)? { "bf16" } else { "fp32" };
        let shown = if precision == Precision::Auto { format!("auto ({arith})") } else { precision.to_string() };
        let label = if network == Network::Resnet18 { format!("{preset} {shown}") } else { format!("{preset} {shown} {network}") };
        let p = label.as_str();
        let (h, w) = (cfg.data.height, cfg.data.width);
        let s = Sequence::new(Domain::parse("city")?, 1, 4).stereo(1, w, h);
        let l = tensor::batch(&[&s.left], device)?;
        let r = tensor::batch(&[&s.right], device)?;
        coudepth::rng::seed_torch(0);
        let learner = StereoLearner::new(&cfg, device)?;
        let mut opt = Adam::new(&learner.vs, 1e-4, 0.9, 0.99);
        let step = time(a.reps, || {
            opt.zero_grad();
            let loss = learner.loss(&l, &r);
            loss.total.backward();
            opt.step();
            coudepth::device::synchronize(device);
        });
        report(&mut results, &format!("stereo train step {h}x{w} batch 1 (fwd+bwd+Adam)"), p, step);
        // The continual step's overhead: FT = loss + backward + Adam; Prop. adds the tracker and
        // the fused regulariser step (gradient of γ·D_t·Σ|θ|·|θ − anchor|, in-place anchor copy).
        let stereo = Learner::Stereo(learner);
        let sample = Sample::Stereo(s.clone());
        let (ft, prop) = ft_vs_prop(a.reps, &stereo, &sample, 0.0, device)?;
        let Learner::Stereo(learner) = stereo else { anyhow::bail!("a stereo learner was built") };
        report(&mut results, &format!("online step FT {h}x{w}"), p, ft);
        report(&mut results, &format!("online step Prop. {h}x{w}"), p, prop);
        println!("| Prop./FT step-time ratio | {p} | {:.3} | | | |", prop.0 / ft.0);
        results.push(json!({"what": "prop_over_ft", "preset": p, "ratio": prop.0 / ft.0}));
        let inf = time(a.reps, || {
            let d = tch::no_grad(|| learner.disparity(&l, &r, false));
            let _ = d.double_value(&[0, 0, 0, 0]);
        });
        report(&mut results, &format!("stereo inference {h}x{w}"), p, inf);
        // The optimiser step alone on the stereo network's gradients: libtorch ops vs the fused
        // CPU pass, without and with the regulariser (Prop.'s continual step).
        let mut reg = coudepth::continual::Regularizer::new(&learner.vs, 1e-2);
        let t = time(a.reps, || opt.step_unfused());
        report(&mut results, "Adam step, libtorch ops", p, t);
        let t = time(a.reps, || opt.step());
        report(&mut results, "Adam step, fused", p, t);
        let t = time(a.reps, || {
            reg.apply(1e-2);
            opt.step_unfused();
        });
        report(&mut results, "regulariser + Adam, libtorch ops", p, t);
        let t = time(a.reps, || {
            opt.step_with_penalty(&mut reg, 1e-2);
        });
        report(&mut results, "regulariser + Adam, fused", p, t);
        let params = coudepth::model::parameter_count(&learner.vs);
        results.push(json!({"what": "parameters", "preset": p, "count": params}));
        // SfM: depth network on both frames, pose network both ways, the SC losses.
        let mut scfg = cfg.clone();
        scfg.mode = coudepth::Mode::Sfm;
        coudepth::rng::seed_torch(0);
        let sfm = Learner::new(&scfg, device)?;
        let v = Sample::Video(Sequence::new(Domain::parse("city")?, 1, 6).video_pair(1, 3, w, h));
        let (ft, prop) = ft_vs_prop(a.reps, &sfm, &v, scfg.loss.sfm_smooth_online, device)?;
        report(&mut results, &format!("SfM online step FT {h}x{w}"), p, ft);
        report(&mut results, &format!("SfM online step Prop. {h}x{w}"), p, prop);
        println!("| SfM Prop./FT step-time ratio | {p} | {:.3} | | | |", prop.0 / ft.0);
        results.push(json!({"what": "sfm_prop_over_ft", "preset": p, "ratio": prop.0 / ft.0}));
    }
    // Frame decode + resize (a KITTI-size PNG to the paper's 320×256) and the replay store.
    let dir = tempfile::tempdir()?;
    let big = Sequence::new(Domain::parse("city")?, 1, 2).stereo(0, 1242, 375);
    let png = dir.path().join("frame.png");
    coudepth::data::io::save_rgb(&big.left, &png)?;
    let t = time(a.reps, || {
        if let Ok(f) = coudepth::data::io::load_rgb(&png) {
            let _ = f.resized(320, 256);
        }
    });
    report(&mut results, "decode 1242x375 PNG + resize to 320x256", "-", t);
    let small = Sample::Stereo(Sequence::new(Domain::parse("city")?, 1, 2).stereo(0, 320, 256));
    let mut store =
        coudepth::continual::ReplayStore::open(&dir.path().join("replay"), 1 << 30, 0, coudepth::continual::replay::Codec::Png)?;
    let mut rng = coudepth::rng::SeededRng::new(0);
    let t = time(a.reps, || {
        let _ = store.admit(&small, &mut rng);
    });
    report(&mut results, "replay store write (stereo 320x256, PNG, fsync)", "-", t);
    let n = store.len();
    let mut i = 0;
    let t = time(a.reps, || {
        let _ = store.get(i % n.max(1));
        i += 1;
    });
    report(&mut results, "replay store read (stereo 320x256, PNG)", "-", t);
    let rss = peak_rss_mb();
    println!("\npeak RSS {rss:.0} MiB; threads {}; device {}", tch::get_num_threads(), a.device);
    results.push(json!({"what": "peak_rss_mib", "value": rss, "threads": tch::get_num_threads()}));
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(())
}
