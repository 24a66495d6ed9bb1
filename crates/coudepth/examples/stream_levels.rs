//! The pre-trained network's online loss over each group's online stream (batch 1, online loss
//! weights, no training): per domain mean and std, per frame. Used to choose a stream whose
//! domain changes are real shifts for the pre-trained network (issue 18).
//!
//! `cargo run --release -p coudepth --example stream_levels -- RUN [key=value ...]`
use coudepth::config::Group;
use coudepth::data::groups::split_set;
use coudepth::data::splits::Split;
use coudepth::train::RunDir;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let run = RunDir::new(&args[0]);
    let mut cfg = run.config()?;
    for s in &args[1..] {
        cfg.set(s)?;
    }
    let learner = run.learner(&cfg)?;
    for g in [Group::Outdoor, Group::Weather, Group::Indoor] {
        if cfg.mode == coudepth::Mode::Sfm && g == Group::Weather {
            continue;
        }
        let set = split_set(&cfg, g, Split::Online)?;
        let mut cur = String::new();
        let mut v: Vec<f64> = Vec::new();
        let flush = |d: &str, v: &[f64]| {
            if v.is_empty() {
                return;
            }
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let s = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            let diffs: Vec<f64> = v.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
            let md = diffs.iter().sum::<f64>() / diffs.len().max(1) as f64;
            println!("{g:8} {d:22} n {:4} mean {m:.4} std {s:.4} mean|Δ| {md:.4}", v.len());
        };
        for i in 0..set.count() {
            let d = set.domain(i)?;
            if d != cur {
                flush(&cur, &v);
                v.clear();
                cur = d;
            }
            let s = set.sample(i)?;
            let l = tch::no_grad(|| learner.loss(&[&s], cfg.loss.sfm_smooth_online))?.0.double_value(&[]);
            v.push(l);
        }
        flush(&cur, &v);
    }
    Ok(())
}
