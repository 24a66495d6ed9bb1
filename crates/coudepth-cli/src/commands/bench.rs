//! `coudepth bench`: timings after warm-up (median and spread over repeats) of the synthetic
//! renderer, the stereo training step (forward + backward + Adam) and inference, at the `tiny`
//! and `paper` presets. Prints a table and writes JSON.

use crate::common::Preset;
use anyhow::Result;
use coudepth::Config;
use coudepth::config::{Mode, Network, Precision};
use coudepth::continual::LossTracker;
use coudepth::data::Sample;
use coudepth::data::synthetic::{Domain, SceneKind, Sequence};
use coudepth::data::tensor;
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
    /// Convolution precisions to time (comma-separated: fp32, bf16).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "fp32")]
    precisions: Vec<Precision>,
    /// Networks to time (comma-separated: resnet18 = the proposed one, diffnet = the paper's
    /// comparison network).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "resnet18")]
    networks: Vec<Network>,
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
    /// Modes compared with the reference (comma-separated: stereo, sfm).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "stereo,sfm")]
    modes: Vec<Mode>,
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
    for round in 0..a.rounds.max(1) {
        for bf16 in [false, true] {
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
    for k in ["reference fp32", "reference bf16", "coudepth fp32", "coudepth bf16"] {
        println!("| {k} | {:.1} | {:.0} | {:.6} |", med(k, "median_ms"), med(k, "peak_rss_mib"), med(k, "loss0"));
    }
    let rel = (loss_ref - loss_me).abs() / loss_ref.abs().max(1e-12);
    println!("\nsame graph: first-step loss reference {loss_ref:.6} vs coudepth {loss_me:.6} (relative difference {rel:.1e})");
    for (mine, theirs) in [("coudepth fp32", "reference fp32"), ("coudepth bf16", "reference fp32"), ("coudepth bf16", "reference bf16")] {
        println!("speed-up {mine} over {theirs}: {:.2}x", med(theirs, "median_ms") / med(mine, "median_ms"));
    }
    if rel > 1e-3 {
        anyhow::bail!("the {mode} reference computes a different loss ({loss_ref} vs {loss_me}): the graphs differ");
    }
    Ok(serde_json::to_value(&rows)?)
}

fn time<F: FnMut()>(reps: usize, mut f: F) -> (f64, f64, f64) {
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
    let med = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        (v[v.len() / 2], v[0], v[v.len() - 1])
    };
    Ok((med(&mut ft_v), med(&mut prop_v)))
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    coudepth::device::set_threads(a.threads)?;
    if let Some(dir) = &a.worker {
        let precision = a.precisions.first().copied().unwrap_or(Precision::Fp32);
        return worker(dir, precision, a.reps.max(1), a.modes.first().copied().unwrap_or(Mode::Stereo));
    }
    if a.against_reference {
        return against_reference(&a);
    }
    let device = coudepth::device::parse_device(&a.device)?;
    let mut results: Vec<serde_json::Value> = Vec::new();
    // Timings mean little without the machine: say which CPU and which of its features.
    let cpu = coudepth::device::CpuInfo::this_machine();
    println!("CPU: {}; libtorch threads {}", cpu.line(), tch::get_num_threads());
    if !cpu.native_bf16() && a.precisions.contains(&Precision::Bf16) {
        println!("note: this CPU has no native bf16 (avx512_bf16 / amx_bf16): libtorch emulates bf16, expect it far slower than fp32");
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
            for q in &a.precisions {
                combos.push((p.name(), *n, *q));
            }
        }
    }
    for &(preset, network, precision) in &combos {
        let mut cfg = Config::preset(preset)?;
        cfg.runtime.device = a.device.clone();
        cfg.model.precision = precision;
        cfg.model.network = network;
        cfg.validate()?;
        let label = if network == Network::Resnet18 { format!("{preset} {precision}") } else { format!("{preset} {precision} {network}") };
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
