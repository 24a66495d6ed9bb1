//! `coudepth bench`: timings after warm-up (median and spread over repeats) of the synthetic
//! renderer, the stereo training step (forward + backward + Adam) and inference, at the `tiny`
//! and `paper` presets. Prints a table and writes JSON.

use anyhow::Result;
use coudepth::Config;
use coudepth::data::synthetic::{Domain, SceneKind, Sequence};
use coudepth::data::tensor;
use coudepth::train::{Adam, StereoLearner};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `coudepth bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Presets to time (comma-separated).
    #[arg(long, default_value = "tiny,paper")]
    presets: String,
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

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    coudepth::device::set_threads(a.threads);
    let device = coudepth::device::parse_device(&a.device)?;
    let mut results: Vec<serde_json::Value> = Vec::new();
    println!("| what | preset | median ms | min ms | max ms | per second |");
    println!("|---|---|---:|---:|---:|---:|");
    let report = |results: &mut Vec<serde_json::Value>, what: &str, preset: &str, (med, lo, hi): (f64, f64, f64)| {
        println!("| {what} | {preset} | {med:.2} | {lo:.2} | {hi:.2} | {:.1} |", 1e3 / med);
        results.push(json!({"what": what, "preset": preset, "median_ms": med, "min_ms": lo, "max_ms": hi, "per_s": 1e3 / med}));
    };
    // Renderer: one 320×256 view with depth, single thread, per scene family.
    for k in [SceneKind::City, SceneKind::Highway, SceneKind::Rooms, SceneKind::Office] {
        let seq = Sequence::new(Domain { kind: k, look: coudepth::data::synthetic::Look::Clear }, 1, 50);
        let mut i = 0;
        let t = time(a.reps, || {
            let _ = seq.render(i % 49, 0, 320, 256);
            i += 1;
        });
        report(&mut results, &format!("render 320x256 view+depth ({})", k.name()), "-", t);
    }
    for p in a.presets.split(',') {
        let mut cfg = Config::preset(p.trim())?;
        cfg.runtime.device = a.device.clone();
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
            if device != tch::Device::Cpu {
                tch::Cuda::synchronize(0);
            }
        });
        report(&mut results, &format!("stereo train step {h}x{w} batch 1 (fwd+bwd+Adam)"), p, step);
        // The continual step's overhead: FT = loss + backward + Adam; Prop. adds the tracker and
        // the fused regulariser step (gradient of γ·D_t·Σ|θ|·|θ − anchor|, in-place anchor copy).
        let mut reg = coudepth::continual::Regularizer::new(&learner.vs, 1e-2);
        let mut tracker = coudepth::continual::LossTracker::new(0.2, 0.01, 0.1, false);
        let (ft, prop) = {
            let mut ft_v = Vec::new();
            let mut prop_v = Vec::new();
            for i in 0..(a.reps.max(1) * 2 + 4) {
                // Alternate so that both see the same machine state.
                for use_reg in [false, true] {
                    let t = Instant::now();
                    opt.zero_grad();
                    let loss = learner.loss(&l, &r).total;
                    let lv = loss.double_value(&[]);
                    loss.backward();
                    if use_reg {
                        let d = tracker.distance(lv);
                        reg.apply(reg.gamma * d);
                        tracker.update(lv);
                    }
                    opt.step();
                    if device != tch::Device::Cpu {
                        tch::Cuda::synchronize(0);
                    }
                    if i >= 4 {
                        if use_reg { prop_v.push(t.elapsed().as_secs_f64() * 1e3) } else { ft_v.push(t.elapsed().as_secs_f64() * 1e3) }
                    }
                }
            }
            let med = |v: &mut Vec<f64>| {
                v.sort_by(|a, b| a.total_cmp(b));
                (v[v.len() / 2], v[0], v[v.len() - 1])
            };
            (med(&mut ft_v), med(&mut prop_v))
        };
        report(&mut results, &format!("online step FT {h}x{w}"), p, ft);
        report(&mut results, &format!("online step Prop. {h}x{w}"), p, prop);
        println!("| Prop./FT step-time ratio | {p} | {:.3} | | | |", prop.0 / ft.0);
        results.push(json!({"what": "prop_over_ft", "preset": p, "ratio": prop.0 / ft.0}));
        let inf = time(a.reps, || {
            let d = tch::no_grad(|| learner.disparity(&l, &r, false));
            let _ = d.double_value(&[0, 0, 0, 0]);
        });
        report(&mut results, &format!("stereo inference {h}x{w}"), p, inf);
        let params = coudepth::model::parameter_count(&learner.vs);
        results.push(json!({"what": "parameters", "preset": p, "count": params}));
    }
    let rss = peak_rss_mb();
    println!("\npeak RSS {rss:.0} MiB; threads {}; device {}", tch::get_num_threads(), a.device);
    results.push(json!({"what": "peak_rss_mib", "value": rss, "threads": tch::get_num_threads()}));
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(())
}
