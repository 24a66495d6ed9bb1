//! Diagnostic for learned SfM intrinsics: can the pose/intrinsics network learn K when depth is
//! right? Trains only the pose network (METHOD.md §1.2) with the SfM loss (§2.3) on the
//! pre-training pairs of one group, with the ground-truth depth (metres, clamped to 0.1–80) in
//! place of the depth network, and prints the mean |predicted − true| intrinsics (pixels) on that
//! group's test pairs as training goes, with the mean loss against the loss of the true depth,
//! pose and intrinsics (the floor). Config keys as for `coudepth pretrain --mode sfm`, on the
//! tiny preset; `model.learn_intrinsics=false` uses the true K (the pose network alone).
//!
//! `cargo run --release -p coudepth --example intrinsics_gt_depth -- GROUP STEPS [key=value ...]`

use coudepth::config::Mode;
use coudepth::data::splits::{Group, Split};
use coudepth::data::{DepthMap, Sample, sets, tensor};
use coudepth::geometry::warp::{k_tensor, pose_tensor};
use coudepth::loss::sfm::sfm_loss;
use coudepth::rng::SeededRng;
use coudepth::train::{Adam, Learner};
use tch::{Device, Kind, Tensor};

type Res<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Inverse depth 1×1×H×W of a ground-truth map.
fn inverse_depth(m: &DepthMap) -> Tensor {
    Tensor::from_slice(&m.data).view([1, 1, m.height as i64, m.width as i64]).clamp(0.1, 80.0).reciprocal()
}

/// Mean |predicted − true| (fx, fy, cx, cy) in pixels over the test pairs.
fn k_error(learner: &Learner, pairs: &[Sample]) -> Res<[f64; 4]> {
    Ok(coudepth::eval::intrinsics_error(learner, pairs)?.ok_or("the test pairs carry no intrinsics")?)
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: intrinsics_gt_depth GROUP STEPS [key=value ...]";
    let group = Group::parse(args.first().ok_or(usage)?)?;
    let steps: usize = args.get(1).ok_or(usage)?.parse()?;
    let mut cfg = coudepth::Config::tiny();
    cfg.mode = Mode::Sfm;
    for kv in &args[2..] {
        cfg.set(kv)?;
    }
    cfg.validate()?;
    tch::manual_seed(cfg.seed as i64);
    let train = sets::split_samples(&cfg, group, Split::Pretrain)?;
    let test: Vec<Sample> = sets::split_samples(&cfg, group, Split::Test)?.into_iter().step_by(2).collect();
    let learner = Learner::new(&cfg, Device::Cpu)?;
    let Learner::Sfm(s) = &learner else { return Err("SfM mode expected".into()) };
    let mut opt = Adam::new(learner.vs(), cfg.pretrain.lr, cfg.pretrain.beta1, cfg.pretrain.beta2);
    let mut rng = SeededRng::new(cfg.seed);
    let e = k_error(&learner, &test)?;
    println!("step 0: |K error| fx {:.2} fy {:.2} cx {:.2} cy {:.2} px", e[0], e[1], e[2], e[3]);
    // The loss with the true depth, pose and intrinsics on the test pairs: the floor.
    let mut floor = 0.0;
    for x in &test {
        let Sample::Video(v) = x else { continue };
        let (Some(k), Some(p), Some(d0), Some(d1)) = (v.k, v.t_from_t1, &v.depth_t, &v.depth_t1) else { continue };
        let a = tensor::batch(&[&v.t], Device::Cpu)?;
        let b = tensor::batch(&[&v.t1], Device::Cpu)?;
        let k = k_tensor(&k, Kind::Float).unsqueeze(0);
        let (f, r) = (pose_tensor(&p.inverse(), Kind::Float), pose_tensor(&p, Kind::Float));
        floor += sfm_loss(&a, &b, &inverse_depth(d0), &inverse_depth(d1), &k, &f, &r, &cfg.loss, 0.0, false).total.double_value(&[]);
    }
    println!("true depth, pose and K on the test pairs: loss {:.4}", floor / test.len().max(1) as f64);
    let mut recent = 0.0;
    let bs = cfg.pretrain.batch_size;
    for step in 1..=steps {
        let batch: Vec<&coudepth::data::VideoSample> = (0..bs)
            .filter_map(|_| match &train[rng.below(train.len())] {
                Sample::Video(v) => Some(v),
                _ => None,
            })
            .collect();
        let mut inv = (Vec::new(), Vec::new());
        for v in &batch {
            let (Some(d0), Some(d1)) = (&v.depth_t, &v.depth_t1) else { return Err(format!("{}: no depth", v.id).into()) };
            inv.0.push(inverse_depth(d0));
            inv.1.push(inverse_depth(d1));
        }
        let a = tensor::batch(&batch.iter().map(|v| &v.t).collect::<Vec<_>>(), Device::Cpu)?;
        let b = tensor::batch(&batch.iter().map(|v| &v.t1).collect::<Vec<_>>(), Device::Cpu)?;
        let (t1_from_t, t_from_t1, k_pred) = s.poses(&a, &b, true);
        let k = if cfg.model.learn_intrinsics {
            k_pred
        } else {
            let ks: Option<Vec<Tensor>> = batch.iter().map(|v| v.k.map(|k| k_tensor(&k, Kind::Float))).collect();
            Tensor::stack(&ks.ok_or("no intrinsics in the data")?, 0)
        };
        let l = sfm_loss(&a, &b, &Tensor::cat(&inv.0, 0), &Tensor::cat(&inv.1, 0), &k, &t1_from_t, &t_from_t1, &cfg.loss, 0.0, false);
        opt.zero_grad();
        l.total.backward();
        opt.step();
        recent += l.total.double_value(&[]);
        if step % (steps / 6).max(1) == 0 || step == steps {
            let e = k_error(&learner, &test)?;
            println!(
                "step {step}: mean loss {:.4} |K error| fx {:.2} fy {:.2} cx {:.2} cy {:.2} px",
                recent / (steps / 6).max(1) as f64,
                e[0],
                e[1],
                e[2],
                e[3]
            );
            recent = 0.0;
        }
    }
    Ok(())
}
