//! How well an SfM run's pose network predicts the motion of its test pairs (issue 17: with the
//! true poses the self-supervised depth network is as good indoors as a supervised one, with
//! learned poses it is not). Per test group (`data.other_group`, then `data.online_group`) and
//! per pair, the pose network's `t1_from_t` (the one the loss warps frame t with) against the
//! truth:
//! - rotation: the angle of the true relative rotation, of the predicted one, and of
//!   R_predᵀ·R_true (the error), degrees;
//! - translation direction: the angle between predicted and true translation, degrees (the
//!   translation's length is only defined up to the depth's scale);
//! - scale consistency: the predicted translation's length in metres, |t_pred| ·
//!   median(true depth) / median(predicted depth), over the true length. Median scaling makes the
//!   depth metric per frame; a pose network whose translation follows the depth network's scale
//!   gives a ratio near 1 in every pair, whatever the ratio's common value. The spread of its
//!   logarithm across pairs is what the loss cannot absorb.
//!
//! `cargo run --release -p coudepth --example sfm_pose_errors -- RUN [key=value ...]`
use coudepth::data::sample::Sample;
use coudepth::eval::suite::TestSet;
use coudepth::geometry::Pose;
use coudepth::geometry::pose::dot;
use coudepth::train::Learner;
use tch::Kind;

mod common;
use common::mean_std;

/// Angle between two vectors, degrees (0 when either is zero).
fn between_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (na, nb) = (norm(a), norm(b));
    if na == 0.0 || nb == 0.0 { 0.0 } else { (dot(a, b) / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees() }
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Median of the finite values of `v` (NaN when none).
fn median(v: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = v.filter(|x| x.is_finite() && *x > 0.0).collect();
    if v.is_empty() { f64::NAN } else { coudepth::stats::median(&mut v) }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (cfg, learner) = common::sfm_run_from_args("usage: sfm_pose_errors RUN [key=value ...]")?;
    let Learner::Sfm(l) = &learner else { return Err("an SfM run".into()) };
    for g in [cfg.data.other_group, cfg.data.online_group] {
        let test = TestSet::load(&cfg, g)?.samples;
        let train = common::pretraining_sample(&cfg, g, test.len())?;
        for (split, samples) in [("test", test), ("pre-training", train)] {
            let (mut rot_true, mut rot_pred, mut rot_err, mut dir_err, mut ln_ratio) = (vec![], vec![], vec![], vec![], vec![]);
            // Loss (total, mask fraction) summed over pairs: the network's depth, poses and K; the
            // same with both translations negated; its depth median-scaled to metres with the
            // true poses and K; the true depth with the true poses and K.
            let mut losses = [[0.0f64; 2]; 4];
            for s in &samples {
                let Sample::Video(v) = s else { continue };
                let (Some(t_from_t1), Some(gt)) = (v.t_from_t1, v.depth_t.as_ref()) else { continue };
                let truth = t_from_t1.inverse();
                let e = common::ExactPair::of(v)?.ok_or("a pair without exact geometry")?;
                let (a, b) = (&e.a, &e.b);
                let (f, r, k) = tch::no_grad(|| l.poses(a, b, false));
                let m: Vec<f64> = Vec::<f64>::try_from(f.to_kind(Kind::Double).flatten(0, -1))?;
                let pred = Pose::from_3x4(&m.try_into().map_err(|_| "a pose that is not 3×4")?);
                rot_true.push(truth.rotation_angle().to_degrees());
                rot_pred.push(pred.rotation_angle().to_degrees());
                // R_predᵀ · R_true: the rotation left over after undoing the prediction.
                rot_err.push(pred.inverse().compose(&truth).rotation_angle().to_degrees());
                dir_err.push(between_deg(pred.t, truth.t));
                let (d0, d1) = tch::no_grad(|| (l.disparity(a, false), l.disparity(b, false)));
                let negate = |m: &tch::Tensor| tch::Tensor::cat(&[m.narrow(2, 0, 3), -m.narrow(2, 3, 1)], 2);
                let metric = |d: &tch::Tensor, truth: &tch::Tensor| d * (truth.median() / d.median());
                let cases = [
                    (d0.shallow_clone(), d1.shallow_clone(), k.shallow_clone(), f.shallow_clone(), r.shallow_clone()),
                    (d0.shallow_clone(), d1.shallow_clone(), k.shallow_clone(), negate(&f), negate(&r)),
                    (
                        metric(&d0, &e.inv_t),
                        metric(&d1, &e.inv_t1),
                        e.k.shallow_clone(),
                        e.t1_from_t.shallow_clone(),
                        e.t_from_t1.shallow_clone(),
                    ),
                    (
                        e.inv_t.shallow_clone(),
                        e.inv_t1.shallow_clone(),
                        e.k.shallow_clone(),
                        e.t1_from_t.shallow_clone(),
                        e.t_from_t1.shallow_clone(),
                    ),
                ];
                for (sum, (i0, i1, k, f, r)) in losses.iter_mut().zip(cases.iter()) {
                    let lo = tch::no_grad(|| coudepth::loss::sfm::sfm_loss(a, b, i0, i1, k, f, r, &cfg.loss, 0.0, false, 1.0));
                    sum[0] += lo.total.double_value(&[]);
                    sum[1] += lo.mask_fraction;
                }
                let depth = learner.predict_depth(s, false)?;
                let scale = median(gt.data.iter().map(|&z| z as f64)) / median(depth.data.iter().map(|&z| z as f64));
                let ratio = norm(pred.t) * scale / norm(truth.t);
                if ratio.is_finite() && ratio > 0.0 {
                    ln_ratio.push(ratio.ln());
                }
            }
            let show = |v: &[f64]| {
                let (m, s) = mean_std(v);
                let mut w = v.to_vec();
                format!("mean {m:.3} ± {s:.3}, median {:.3}", if w.is_empty() { f64::NAN } else { coudepth::stats::median(&mut w) })
            };
            println!("{} {split} ({} pairs)", g.name(), rot_err.len());
            println!("  rotation true, deg: {}", show(&rot_true));
            println!("  rotation predicted, deg: {}", show(&rot_pred));
            println!("  rotation error, deg: {}", show(&rot_err));
            println!("  translation direction error, deg: {}", show(&dir_err));
            let n = rot_err.len().max(1) as f64;
            for (name, [lo, mf]) in [
                "network's depth, pose and K",
                "the same, translations negated",
                "network's depth (median-scaled), true pose and K",
                "true depth, pose and K",
            ]
            .iter()
            .zip(losses)
            {
                println!("  loss (no smoothness) with {name}: {:.4}, auto-mask keeps {:.1} %", lo / n, 100.0 * mf / n);
            }
            let (ml, sl) = mean_std(&ln_ratio);
            println!("  metric translation / true: geometric mean {:.3}, std of its ln {sl:.3} ({} pairs)", ml.exp(), ln_ratio.len());
        }
    }
    Ok(())
}
