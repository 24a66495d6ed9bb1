//! Diagnostic for learned SfM intrinsics: can the pose/intrinsics network learn K when depth is
//! right? Trains only the pose network (METHOD.md §1.2) with the SfM loss (§2.3) on the
//! pre-training pairs of one group, with the ground-truth depth (metres, clamped to 0.1–80) in
//! place of the depth network, and prints the mean |predicted − true| intrinsics (pixels) on that
//! group's test pairs as training goes, with the mean loss against the loss of the true depth,
//! pose and intrinsics (the floor). Config keys as for `coudepth pretrain --mode sfm`, on the
//! tiny preset; `model.learn_intrinsics=false` uses the true K (the pose network alone).
//!
//! `cargo run --release -p coudepth --example intrinsics_gt_depth -- GROUP STEPS [key=value ...]`
//!
//! `depth_scale=S` among the keys trains on the ground-truth depth × S (the translations × S;
//! the loss is the same): metric outdoor translations of ~1 m a frame are 100 in the pose
//! head's 0.01-scaled outputs, which that tiny network does not reach in 3000 steps.
//!
//! With `landscape` in place of STEPS it prints the loss at the true poses and K for the true
//! depth, a constant depth and halfway between: whether the loss prefers the true depth at all.
//!
//! With `profile` (or `profile=fy,cy`: only those) in place of STEPS it asks instead whether the
//! group's motion determines K at all (identifiability): for each intrinsic scaled (fx, fy:
//! ×0.75, ×1.33) or shifted (cx, cy: ±5 % of the image) away from the truth, the ground-truth depth stays and both poses of 8 test
//! pairs are re-optimised (300 Adam steps from the true poses; the lowest loss met is kept) to
//! the best the wrong K allows. A parameter the motion determines raises this best loss
//! clearly (issue 17's criterion: by ≥ 2 % for every move); one it does not leaves it flat,
//! whatever the network does. `data.motion=rich` and `data.camera_shake` add rotation to the
//! motion.

use coudepth::config::Mode;
use coudepth::data::splits::{Group, Split};
use coudepth::data::{Sample, groups, tensor};
use coudepth::geometry::warp::{k_tensor, pose_tensor};
use coudepth::loss::sfm::sfm_loss;
use coudepth::model::pose::pose_matrix;
use coudepth::rng::SeededRng;
use coudepth::train::{Adam, Learner};
use tch::{Device, Kind, Tensor};

mod common;
use common::{ExactPair, inverse_depth};

type Res<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Mean |predicted − true| (fx, fy, cx, cy) in pixels over the test pairs.
fn k_error(learner: &Learner, pairs: &[Sample]) -> Res<[f64; 4]> {
    Ok(coudepth::eval::intrinsics_error(learner, pairs)?.ok_or("the test pairs carry no intrinsics")?)
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: intrinsics_gt_depth GROUP (STEPS | profile) [key=value ...]";
    let group = Group::parse(args.first().ok_or(usage)?)?;
    let mut cfg = coudepth::Config::tiny();
    cfg.mode = Mode::Sfm;
    // `depth_scale=S` (training only): the ground-truth depth, and so the translation the pose
    // network must output, is multiplied by S; the loss does not change (SfM's scale ambiguity),
    // but the 0.01-scaled translation outputs need S× less range (metric driving is 1 m a frame,
    // 100 in raw outputs).
    let mut scale = 1.0;
    for kv in &args[2..] {
        match kv.strip_prefix("depth_scale=") {
            Some(v) => scale = v.parse()?,
            None => cfg.set(kv)?,
        }
    }
    cfg.validate()?;
    tch::manual_seed(cfg.seed as i64);
    let test: Vec<Sample> = groups::split_samples(&cfg, group, Split::Test)?.into_iter().step_by(2).collect();
    if args.get(1).map(String::as_str) == Some("landscape") {
        return landscape(&cfg, &test);
    }
    if let Some(which) = args.get(1).and_then(|a| a.strip_prefix("profile")) {
        return profile(&cfg, &test, which.strip_prefix('=').unwrap_or("fx,fy,cx,cy"));
    }
    let steps: usize = args.get(1).ok_or(usage)?.parse()?;
    let train = groups::split_samples(&cfg, group, Split::Pretrain)?;
    let learner = Learner::new(&cfg, Device::Cpu)?;
    let Learner::Sfm(s) = &learner else { return Err("SfM mode expected".into()) };
    let mut opt = Adam::new(learner.vs(), cfg.pretrain.lr, cfg.pretrain.beta1, cfg.pretrain.beta2);
    let mut rng = SeededRng::new(cfg.seed);
    let e = k_error(&learner, &test)?;
    println!("step 0: |K error| fx {:.2} fy {:.2} cx {:.2} cy {:.2} px", e[0], e[1], e[2], e[3]);
    // The loss on the test pairs with the true depth and K: at the true poses (the floor) and
    // at no motion (what a pose network that learned nothing gives).
    let truth = test_loss(&cfg, &test, scale, Poses::True)?;
    let still = test_loss(&cfg, &test, scale, Poses::None)?;
    println!("true depth and K on the test pairs: loss {truth:.4} at the true poses, {still:.4} at no motion");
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
            inv.0.push(inverse_depth(d0, scale));
            inv.1.push(inverse_depth(d1, scale));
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
        let l = sfm_loss(&a, &b, &Tensor::cat(&inv.0, 0), &Tensor::cat(&inv.1, 0), &k, &t1_from_t, &t_from_t1, &cfg.loss, 0.0, false, 1.0);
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
    let learned = test_loss(&cfg, &test, scale, Poses::Learned(s))?;
    println!("test pairs, true depth: loss {learned:.4} at the learned poses and K (true poses {truth:.4}, no motion {still:.4})");
    Ok(())
}

/// Which poses (and K) [`test_loss`] warps with.
enum Poses<'a> {
    /// The ground truth's, with the true K.
    True,
    /// Identity both ways, with the true K.
    None,
    /// The network's, with its K (the true K when it does not learn K).
    Learned(&'a coudepth::train::SfmLearner),
}

/// Mean SfM loss (METHOD.md §2.3) over the test pairs with the ground-truth depth × `scale`.
fn test_loss(cfg: &coudepth::Config, test: &[Sample], scale: f64, poses: Poses) -> Res<f64> {
    let (mut sum, mut n) = (0.0, 0);
    for x in test {
        let Sample::Video(v) = x else { continue };
        let (Some(k), Some(p), Some(d0), Some(d1)) = (v.k, v.t_from_t1, &v.depth_t, &v.depth_t1) else { continue };
        let a = tensor::batch(&[&v.t], Device::Cpu)?;
        let b = tensor::batch(&[&v.t1], Device::Cpu)?;
        let mut k = k_tensor(&k, Kind::Float).unsqueeze(0);
        let mut p = p;
        p.t = p.t.map(|x| x * scale);
        let (f, r) = match poses {
            Poses::True => (pose_tensor(&p.inverse(), Kind::Float), pose_tensor(&p, Kind::Float)),
            Poses::None => {
                let i = coudepth::geometry::Pose::identity();
                (pose_tensor(&i, Kind::Float), pose_tensor(&i, Kind::Float))
            }
            Poses::Learned(s) => {
                let (f, r, kp) = tch::no_grad(|| s.poses(&a, &b, false));
                if cfg.model.learn_intrinsics {
                    k = kp;
                }
                (f, r)
            }
        };
        let l =
            tch::no_grad(|| sfm_loss(&a, &b, &inverse_depth(d0, scale), &inverse_depth(d1, scale), &k, &f, &r, &cfg.loss, 0.0, false, 1.0));
        sum += l.total.double_value(&[]);
        n += 1;
    }
    Ok(sum / n.max(1) as f64)
}

/// Does the SfM loss prefer the true depth at all? With the true poses and K of every test
/// pair, the mean loss (METHOD.md §2.3, no smoothness) at the true depth, at a constant depth
/// (each frame's median), and at the two blended (inverse depth halfway). A loss that is as low
/// at the constant as at the truth gives a depth network nothing to learn from, whatever the
/// pose network does.
fn landscape(cfg: &coudepth::Config, test: &[Sample]) -> Res<()> {
    let mut sums = [0.0f64; 3];
    let mut n = 0;
    for x in test {
        let Sample::Video(v) = x else { continue };
        let Some(e) = ExactPair::of(v)? else { continue };
        let (i0, i1) = (&e.inv_t, &e.inv_t1);
        let flat = |t: &Tensor| t.ones_like() * t.median();
        let cases = [(i0.shallow_clone(), i1.shallow_clone()), (flat(i0), flat(i1)), ((i0 + flat(i0)) / 2.0, (i1 + flat(i1)) / 2.0)];
        for (sum, (c0, c1)) in sums.iter_mut().zip(cases.iter()) {
            *sum += e.loss(cfg, c0, c1);
        }
        n += 1;
    }
    let m = |s: f64| s / n.max(1) as f64;
    println!(
        "{n} test pairs, true poses and K: loss {:.4} at the true depth, {:.4} halfway, {:.4} at a constant depth (no motion: {:.4})",
        m(sums[0]),
        m(sums[2]),
        m(sums[1]),
        test_loss(cfg, test, 1.0, Poses::None)?
    );
    Ok(())
}

/// (tx, ty, tz, a0, a1, a2) of a pose, the layout of [`pose_matrix`].
fn pose6(p: &coudepth::geometry::Pose) -> [f32; 6] {
    let a = p.euler();
    [p.t[0], p.t[1], p.t[2], a[0], a[1], a[2]].map(|x| x as f32)
}

/// The identifiability profile (module docs): the best loss over both poses of every pair, with
/// ground-truth depth and each intrinsic moved off the truth, against the loss at the true K.
/// `which`: the intrinsics to move, comma-separated.
fn profile(cfg: &coudepth::Config, test: &[Sample], which: &str) -> Res<()> {
    // (pair, depth t, depth t+1, t_from_t1, K) of the first 8 pairs that carry them all.
    let pairs: Vec<_> = test
        .iter()
        .filter_map(|x| match x {
            Sample::Video(v) => Some((v, v.depth_t.as_ref()?, v.depth_t1.as_ref()?, v.t_from_t1?, v.k?)),
            _ => None,
        })
        .take(8)
        .collect();
    let Some(&(first, _, _, _, k0)) = pairs.first() else { return Err("no test pair with depth, pose and K".into()) };
    let (w, h) = (first.t.width as f64, first.t.height as f64);
    let a = tensor::batch(&pairs.iter().map(|p| &p.0.t).collect::<Vec<_>>(), Device::Cpu)?;
    let b = tensor::batch(&pairs.iter().map(|p| &p.0.t1).collect::<Vec<_>>(), Device::Cpu)?;
    let inv0 = Tensor::cat(&pairs.iter().map(|p| inverse_depth(p.1, 1.0)).collect::<Vec<_>>(), 0);
    let inv1 = Tensor::cat(&pairs.iter().map(|p| inverse_depth(p.2, 1.0)).collect::<Vec<_>>(), 0);
    let k_true = Tensor::stack(&pairs.iter().map(|p| k_tensor(&p.4, Kind::Float)).collect::<Vec<_>>(), 0);
    let fwd: Vec<f32> = pairs.iter().flat_map(|p| pose6(&p.3.inverse())).collect();
    let rev: Vec<f32> = pairs.iter().flat_map(|p| pose6(&p.3)).collect();
    let n = pairs.len() as i64;
    let (fwd, rev) = (Tensor::from_slice(&fwd).view([n, 6]), Tensor::from_slice(&rev).view([n, 6]));
    let loss = |k: &Tensor, f: &Tensor, r: &Tensor| {
        sfm_loss(&a, &b, &inv0, &inv1, k, &pose_matrix(f), &pose_matrix(r), &cfg.loss, 0.0, false, 1.0).total
    };
    // Both poses re-optimised from the truth under intrinsics `k`: (loss at the true poses, best loss).
    let best = |k: &Tensor| -> (f64, f64) {
        let at_truth = tch::no_grad(|| loss(k, &fwd, &rev)).double_value(&[]);
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let f = vs.root().var_copy("fwd", &fwd);
        let r = vs.root().var_copy("rev", &rev);
        // Cosine decay 1e-2 → 1e-4: large enough to move a driving pair's translation by a metre
        // (the principal point trades against it), fine enough at the end for millimetres.
        let steps = 300;
        let mut opt = Adam::new(&vs, 1e-2, 0.9, 0.999);
        // The lowest loss met on the way (the first is at the true poses): Adam at 1e-2 can end
        // above where it passed, and the profile is an upper bound on the best loss anyway.
        let mut lowest = at_truth;
        for i in 0..steps {
            opt.lr = 1e-4 + 0.5 * (1e-2 - 1e-4) * (1.0 + (std::f64::consts::PI * i as f64 / steps as f64).cos());
            let l = loss(k, &f, &r);
            lowest = lowest.min(l.double_value(&[]));
            opt.zero_grad();
            l.backward();
            opt.step();
        }
        (at_truth, lowest.min(tch::no_grad(|| loss(k, &f, &r)).double_value(&[])))
    };
    println!("{n} test pairs; the first one's true K: fx {:.1} fy {:.1} cx {:.1} cy {:.1} px", k0.fx, k0.fy, k0.cx, k0.cy);
    let (t0, b0) = best(&k_true);
    println!("true K: loss {t0:.4} at the true poses, {b0:.4} at the best poses\n");
    println!("| intrinsic | moved to | loss, true poses | loss, best poses | best − best at true K | determined (≥ 2 %) |");
    println!("|---|---|---:|---:|---:|---|");
    for (i, name) in ["fx", "fy", "cx", "cy"].iter().enumerate().filter(|(_, n)| which.split(',').any(|w| w == **n)) {
        // Focal lengths are scaled, the principal point is shifted (pixels).
        // The moves of issue 17's criterion: ×0.75 / ×1.33, ±5 % of the image.
        let moves: Vec<(String, f64)> = if i < 2 {
            [0.75, 1.33].iter().map(|f| (format!("×{f}"), *f)).collect()
        } else {
            let size = if i == 2 { w } else { h };
            [-0.05, 0.05].iter().map(|f| (format!("{:+.1} px", f * size), f * size)).collect()
        };
        let (row, col) = [(0, 0), (1, 1), (0, 2), (1, 2)][i];
        for (label, m) in moves {
            let k = k_true.copy();
            let entry = k_true.select(1, row).select(1, col);
            let moved = if i < 2 { &entry * m } else { &entry + m };
            let _ = k.select(1, row).select(1, col).copy_(&moved);
            let (t, bst) = best(&k);
            let rise = (bst - b0) / b0;
            println!(
                "| {name} | {label} | {t:.4} | {bst:.4} | {:+.4} ({:+.1} %) | {} |",
                bst - b0,
                100.0 * rise,
                if rise >= 0.02 { "yes" } else { "no" }
            );
        }
    }
    Ok(())
}
