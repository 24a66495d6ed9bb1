//! What an SfM depth network predicts on the test sets of the run's two groups
//! (`data.other_group`, then `data.online_group`), beyond the AbsRel (issue 17: indoor depth
//! that stays at the constant's level). Per group:
//! - the distribution of the depth head's sigmoid (percentiles, and the share of pixels under
//!   1e-3 or over 0.99: saturated, so no gradient reaches the network there);
//! - per image, the spread of ln(depth) predicted against the ground truth's (a flat prediction
//!   has a spread near 0) and the Pearson correlation of ln(predicted) with ln(true) depth (the
//!   structure, whatever the scale), averaged over the images;
//! - the median-scaling factor median(true)/median(predicted) across images (its spread says
//!   whether the network's scale follows the scene's);
//! - the median-scaled AbsRel, as `eval` computes it (Garg crop and clamp by the run's protocol);
//! - the mean-map baseline of `eval --baselines` (the per-pixel geometric mean of the group's
//!   pre-training ground truth, median-scaled per test image like the network): what image
//!   position alone (road below, sky above) tells; a network that only learns the layout does
//!   about as well;
//! - the SfM loss (METHOD.md §2.3, no smoothness) with the true poses and K, on the test pairs
//!   and on as many pre-training pairs, at the true depth, at the network's depth and at the
//!   mean map (both median-scaled to the truth per frame) and at a constant depth: whether the
//!   loss prefers the truth to what the network learned, and whether the network fits its
//!   training pairs better than the test pairs (over-fitting).
//!
//! `cargo run --release -p coudepth --example sfm_errors -- RUN [key=value ...]`
use coudepth::data::sample::Sample;
use coudepth::data::tensor;
use coudepth::eval::protocol_for;
use coudepth::eval::suite::TestSet;
use coudepth::train::Learner;
use tch::{Device, Kind};

mod common;
use common::{ExactPair, inverse_depth, mean_std};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (cfg, learner) = common::sfm_run_from_args("usage: sfm_errors RUN [key=value ...]")?;
    let Learner::Sfm(l) = &learner else { return Err("an SfM run".into()) };
    for g in [cfg.data.other_group, cfg.data.online_group] {
        let set = TestSet::load(&cfg, g)?;
        let p = protocol_for(&cfg, g == coudepth::data::splits::Group::Indoor, true);
        let mut sig_all = Vec::new();
        let (mut spread_pred, mut spread_gt, mut corr, mut scale) = (vec![], vec![], vec![], vec![]);
        for s in &set.samples {
            let Sample::Video(v) = s else { continue };
            let Some(gt) = v.depth_t.as_ref() else { continue };
            let x = tensor::batch(&[&v.t], Device::Cpu)?;
            let sig = tch::no_grad(|| l.depth.forward_t(&x, false)).to_kind(Kind::Float);
            let disp: Vec<f32> = Vec::<f32>::try_from(coudepth::model::sfm_disparity(&sig).flatten(0, -1))?;
            let sig: Vec<f32> = Vec::<f32>::try_from(sig.flatten(0, -1))?;
            // Valid pixels: GT inside the protocol's range (and crop); pairs (ln pred, ln gt).
            let (w, h) = (gt.width, gt.height);
            let mut pairs = Vec::new();
            for vv in 0..h {
                for u in 0..w {
                    let z = gt.get(u, vv) as f64;
                    if !(z > p.min_depth && z < p.max_depth) || (p.garg_crop && !coudepth::eval::metrics::in_garg_crop(vv, u, h, w)) {
                        continue;
                    }
                    let i = (vv * w + u) as usize;
                    sig_all.push(sig[i] as f64);
                    pairs.push((-(disp[i] as f64).ln(), z.ln()));
                }
            }
            if pairs.len() < 2 {
                continue;
            }
            let lp: Vec<f64> = pairs.iter().map(|q| q.0).collect();
            let lg: Vec<f64> = pairs.iter().map(|q| q.1).collect();
            let ((mp, sp), (mg, sgt)) = (mean_std(&lp), mean_std(&lg));
            spread_pred.push(sp);
            spread_gt.push(sgt);
            let cov = pairs.iter().map(|(a, b)| (a - mp) * (b - mg)).sum::<f64>() / pairs.len() as f64;
            corr.push(if sp > 0.0 && sgt > 0.0 { cov / (sp * sgt) } else { 0.0 });
            let (mut lp, mut lg) = (lp, lg);
            scale.push(coudepth::stats::median(&mut lg) - coudepth::stats::median(&mut lp));
        }
        let n = sig_all.len().max(1) as f64;
        let lo = sig_all.iter().filter(|&&s| s < 1e-3).count() as f64 / n;
        let hi = sig_all.iter().filter(|&&s| s > 0.99).count() as f64 / n;
        println!("{} ({} images, {} px)", g.name(), corr.len(), sig_all.len());
        println!(
            "  sigmoid p0 {:.4} p5 {:.4} p50 {:.4} p95 {:.4} p100 {:.4}; under 1e-3 {:.1} %, over 0.99 {:.1} %",
            coudepth::stats::quantile(&mut sig_all, 0.0),
            coudepth::stats::quantile(&mut sig_all, 0.05),
            coudepth::stats::quantile(&mut sig_all, 0.5),
            coudepth::stats::quantile(&mut sig_all, 0.95),
            coudepth::stats::quantile(&mut sig_all, 1.0),
            100.0 * lo,
            100.0 * hi
        );
        let (msp, _) = mean_std(&spread_pred);
        let (msg, _) = mean_std(&spread_gt);
        let (mc, sc) = mean_std(&corr);
        println!("  per image: std ln(depth) predicted {msp:.3} against true {msg:.3}; corr(ln pred, ln true) {mc:.3} ± {sc:.3}");
        let (ml, sl) = mean_std(&scale);
        println!("  median-scaling factor: geometric mean {:.3}, std of its ln {sl:.3}", ml.exp());
        let ours = coudepth::eval::evaluate(&set.samples, &p, false, &mut |x| learner.predict_depth(x, false))?;
        println!("  median-scaled AbsRel (eval's) {:.4}", ours.mean.abs_rel);
        use coudepth::data::splits::{Split, render_split_sampled};
        let frames = coudepth::eval::suite::MEAN_MAP_FRAMES;
        let map = coudepth::eval::mean_depth_map(&render_split_sampled(&cfg, g, Split::Pretrain, frames, &mut || {}), false, p.max_depth)
            .ok_or("no pre-training ground truth")?;
        let layout = coudepth::eval::evaluate(&set.samples, &p, false, &mut |_| Ok(map.clone()))?;
        println!("  mean-map baseline (eval --baselines' \"mean map\") {:.4}", layout.mean.abs_rel);
        let train = common::pretraining_sample(&cfg, g, set.samples.len())?;
        for (name, pairs) in [("test", &set.samples), ("pre-training", &train)] {
            let e = exact_losses(&cfg, l, pairs, &map)?;
            println!(
                "  loss with true poses and K, {name} pairs: true depth {:.4}, network {:.4}, mean map {:.4}, constant {:.4}",
                e[0], e[1], e[2], e[3]
            );
        }
    }
    Ok(())
}

/// Mean SfM loss (no smoothness) over the pairs with the true poses and K, at the true depth,
/// the network's, the mean map and a constant (the last three median-scaled to the truth per
/// frame, the constant at the truth's median).
fn exact_losses(
    cfg: &coudepth::Config,
    l: &coudepth::train::learner::SfmLearner,
    pairs: &[Sample],
    map: &coudepth::data::DepthMap,
) -> Result<[f64; 4], Box<dyn std::error::Error>> {
    let mut sums = [0.0f64; 4];
    let mut n = 0;
    let m = inverse_depth(map, 1.0);
    for x in pairs {
        let Sample::Video(v) = x else { continue };
        let Some(e) = ExactPair::of(v)? else { continue };
        let (g0, g1) = (&e.inv_t, &e.inv_t1);
        // Inverse depth `pred` scaled so that its median matches the truth's `gt`.
        let scaled = |pred: &tch::Tensor, gt: &tch::Tensor| pred * (gt.median() / pred.median());
        let net = |im: &tch::Tensor| tch::no_grad(|| l.disparity(im, false)).to_kind(Kind::Float);
        let flat = |t: &tch::Tensor| t.ones_like() * t.median();
        let cases = [
            (g0.shallow_clone(), g1.shallow_clone()),
            (scaled(&net(&e.a), g0), scaled(&net(&e.b), g1)),
            (scaled(&m, g0), scaled(&m, g1)),
            (flat(g0), flat(g1)),
        ];
        for (sum, (c0, c1)) in sums.iter_mut().zip(cases.iter()) {
            *sum += e.loss(cfg, c0, c1);
        }
        n += 1;
    }
    Ok(sums.map(|s| s / n.max(1) as f64))
}
