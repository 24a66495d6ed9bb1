//! Where a stereo network's depth error is: AbsRel contribution, signed log bias and pixel share
//! per ground-truth depth band, and for the pixels of the right view that the left one does not
//! see (its right edge, `u + fx·B/Z > W − 1`) against the rest, on the test sets of the run's
//! two groups (`data.other_group`, then `data.online_group`) under its protocol (issue 17), and the predicted disparity of the pixels whose true
//! disparity is under 2 px (does it lock to whole pixels?).
//!
//! `cargo run --release -p coudepth --example stereo_errors -- RUN [key=value ...]`
use coudepth::data::sample::{DepthMap, Sample};
use coudepth::eval::metrics::in_garg_crop;
use coudepth::eval::protocol_for;
use coudepth::eval::suite::TestSet;
use coudepth::train::{Learner, RunDir};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let run = RunDir::new(&args[0]);
    let mut cfg = run.config()?;
    for s in &args[1..] {
        cfg.set(s)?;
    }
    let Learner::Stereo(l) = run.learner(&cfg)? else { return Err("a stereo run".into()) };
    let bands = [0.0, 5.0, 10.0, 20.0, 40.0, 80.0];
    // Index of the GT depth band of z (metres); the last band takes anything beyond.
    let band_of = |z: f64| bands.windows(2).position(|r| z >= r[0] && z < r[1]).unwrap_or(4);
    for g in [cfg.data.other_group, cfg.data.online_group] {
        let set = TestSet::load(&cfg, g)?;
        let p = protocol_for(&cfg, false, false);
        // Per band: (sum |p−g|/g, sum ln(p/g), n); index 5 = right-edge unmatched, 6 = matched.
        let mut acc = [(0.0f64, 0.0f64, 0usize); 7];
        // Near pixels (GT < 5 m) by image row (eighths of the height) and column (thirds).
        let mut near_rows = [(0.0f64, 0usize); 8];
        let mut near_cols = [(0.0f64, 0usize); 3];
        // Sub-pixel: by GT disparity (pixels) in [0, 0.5), [0.5, 1), [1, 1.5), [1.5, 2): the sum of
        // the predicted disparity (pixels), the count of predictions within 0.15 px of an integer
        // (30 % if the fractional part were uniform; more = pixel-locking), and n.
        let mut subpx = [(0.0f64, 0usize, 0usize); 4];
        for s in &set.samples {
            let Sample::Stereo(x) = s else { continue };
            let gt: &DepthMap = x.depth_right.as_ref().ok_or("no right depth")?;
            let pred = l.predict_depth(x, false, None)?;
            let (w, h) = (gt.width, gt.height);
            for v in 0..h {
                for u in 0..w {
                    let (gv, pv) = (gt.get(u, v) as f64, pred.get(u, v) as f64);
                    if !(gv > p.min_depth && gv < p.max_depth) || (p.garg_crop && !in_garg_crop(v, u, h, w)) || pv <= 0.0 {
                        continue;
                    }
                    let pv = if p.clamp { pv.clamp(p.min_depth, p.max_depth) } else { pv };
                    let (e, b) = ((pv - gv).abs() / gv, (pv / gv).ln());
                    let band = band_of(gv);
                    if gv < 5.0 {
                        let r = (8 * v / h) as usize;
                        near_rows[r].0 += b;
                        near_rows[r].1 += 1;
                        let c = (3 * u / w) as usize;
                        near_cols[c].0 += b;
                        near_cols[c].1 += 1;
                    }
                    let (gd, pd) = (x.k.fx * x.baseline / gv, x.k.fx * x.baseline / pv);
                    if gd < 2.0 {
                        let s = &mut subpx[(gd / 0.5) as usize];
                        s.0 += pd;
                        s.1 += usize::from((pd - pd.round()).abs() < 0.15);
                        s.2 += 1;
                    }
                    let unmatched = u as f64 + gd > (w - 1) as f64;
                    for i in [band, if unmatched { 5 } else { 6 }] {
                        acc[i].0 += e;
                        acc[i].1 += b;
                        acc[i].2 += 1;
                    }
                }
            }
        }
        // The loss at the ground-truth disparity against the loss at the prediction: if the
        // truth scores worse, the loss (not the optimiser) prefers the network's answer.
        let (mut lp, mut lg, mut sp, mut sg, mut n) = (0.0, 0.0, 0.0, 0.0, 0);
        // Per GT depth band: the photometric error (mean over channels) at the prediction and at
        // the GT disparity, summed, and the pixel count.
        let mut band_photo = [(0.0f64, 0.0f64, 0usize); 5];
        for s in &set.samples {
            let Sample::Stereo(x) = s else { continue };
            let gt = x.depth_right.as_ref().ok_or("no right depth")?;
            let lt = coudepth::data::tensor::batch(&[&x.left], tch::Device::Cpu)?;
            let rt = coudepth::data::tensor::batch(&[&x.right], tch::Device::Cpu)?;
            let dp = tch::no_grad(|| l.disparity(&lt, &rt, false));
            // GT disparity (width fraction); sky (depth 0) gets the prediction's value.
            let w = gt.width as f64;
            let g: Vec<f32> =
                gt.data.iter().map(|&z| if z > 0.0 { (x.k.fx * x.baseline / (z as f64 * w)).min(0.3) as f32 } else { f32::NAN }).collect();
            let gtd = tch::Tensor::from_slice(&g).view([1, 1, gt.height as i64, gt.width as i64]);
            let gtd = dp.where_self(&gtd.isnan(), &gtd);
            let a = coudepth::loss::stereo::stereo_loss(&lt, &rt, &dp, &cfg.loss);
            let b = coudepth::loss::stereo::stereo_loss(&lt, &rt, &gtd, &cfg.loss);
            let map = |d: &tch::Tensor| -> Result<Vec<f32>, tch::TchError> {
                let recon = coudepth::geometry::warp::reconstruct_right_from_left(&lt, d);
                let e = coudepth::loss::photometric(&recon, &rt, cfg.loss.l1_weight, cfg.loss.ssim_weight);
                Vec::<f32>::try_from(e.mean_dim(1, false, tch::Kind::Float).flatten(0, -1))
            };
            let (ep, eg) = (map(&dp)?, map(&gtd)?);
            for (i, &z) in gt.data.iter().enumerate() {
                let z = z as f64;
                if !(z > p.min_depth && z < p.max_depth) {
                    continue;
                }
                let band = band_of(z);
                band_photo[band].0 += ep[i] as f64;
                band_photo[band].1 += eg[i] as f64;
                band_photo[band].2 += 1;
            }
            lp += a.photometric.double_value(&[]);
            lg += b.photometric.double_value(&[]);
            sp += a.smoothness.double_value(&[]);
            sg += b.smoothness.double_value(&[]);
            n += 1;
        }
        let n = n as f64;
        println!("  photometric at prediction {:.4}, at GT {:.4}; smoothness {:.4} / {:.4}", lp / n, lg / n, sp / n, sg / n);
        let by_band: Vec<String> = band_photo
            .iter()
            .zip(["0-5", "5-10", "10-20", "20-40", "40-80"])
            .map(|((a, b, c), name)| format!("{name} m {:.4} / {:.4}", a / (*c).max(1) as f64, b / (*c).max(1) as f64))
            .collect();
        println!("  photometric at prediction / at GT by GT depth band: {}", by_band.join(", "));
        let total: usize = acc[..5].iter().map(|a| a.2).sum();
        let sum_e: f64 = acc[..5].iter().map(|a| a.0).sum();
        println!("{} ({} px, pixel-pooled AbsRel {:.4})", g.name(), total, sum_e / total as f64);
        let f =
            |a: &[(f64, usize)]| a.iter().map(|(b, n)| format!("{:+.2} ({})", b / (*n).max(1) as f64, n)).collect::<Vec<_>>().join("  ");
        println!("  near (<5 m) mean ln(pred/gt) by row eighth: {}", f(&near_rows));
        println!("  near (<5 m) mean ln(pred/gt) by column third: {}", f(&near_cols));
        for (i, (sum, locked, n)) in subpx.iter().enumerate() {
            let m = (*n).max(1) as f64;
            println!(
                "  GT disparity {:.1}-{:.1} px ({n} px): mean predicted {:.2} px, {:.0} % within 0.15 px of an integer",
                0.5 * i as f64,
                0.5 * (i + 1) as f64,
                sum / m,
                100.0 * *locked as f64 / m
            );
        }
        let names = ["0-5 m", "5-10 m", "10-20 m", "20-40 m", "40-80 m", "unmatched", "matched"];
        for (n, a) in names.iter().zip(acc.iter()) {
            if a.2 == 0 {
                continue;
            }
            println!(
                "  {n:10} share {:5.1} %  AbsRel {:.4}  mean ln(pred/gt) {:+.3}  share of the AbsRel sum {:5.1} %",
                100.0 * a.2 as f64 / total as f64,
                a.0 / a.2 as f64,
                a.1 / a.2 as f64,
                100.0 * a.0 / sum_e
            );
        }
    }
    Ok(())
}
