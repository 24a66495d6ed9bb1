//! Shared by the SfM diagnostics (`intrinsics_gt_depth`, `sfm_errors`, `sfm_pose_errors`): a test pair with its
//! exact geometry, as the SfM loss (METHOD.md §2.3) takes it, and the loss at any depth.
// Each diagnostic includes this module and uses a part of it.
#![allow(dead_code)]

use coudepth::data::sample::Sample;
use coudepth::data::splits::{Group, Split};
use coudepth::data::{DepthMap, VideoSample, tensor};
use coudepth::geometry::warp::{k_tensor, pose_tensor};
use coudepth::train::{Learner, RunDir};
use tch::{Device, Kind, Tensor};

/// Inverse depth 1×1×H×W of a ground-truth map (metres clamped to 0.1–80), in units of
/// `scale` metres: 1 / (depth · scale) — SfM's depth is defined up to a scale.
pub fn inverse_depth(m: &DepthMap, scale: f64) -> Tensor {
    Tensor::from_slice(&m.data).view([1, 1, m.height as i64, m.width as i64]).clamp(0.1, 80.0).reciprocal() / scale
}

/// One pair's frames (normalised 1×3×H×W), true K (1×3×3, pixels), both true poses
/// (`t1_from_t`, `t_from_t1`, 1×3×4, metres) and true inverse depths of both frames.
pub struct ExactPair {
    pub a: Tensor,
    pub b: Tensor,
    pub k: Tensor,
    pub t1_from_t: Tensor,
    pub t_from_t1: Tensor,
    pub inv_t: Tensor,
    pub inv_t1: Tensor,
}

impl ExactPair {
    /// The pair's exact geometry; `None` when it lacks K, the pose or either depth.
    pub fn of(v: &VideoSample) -> coudepth::Result<Option<ExactPair>> {
        let (Some(k), Some(p), Some(d0), Some(d1)) = (v.k, v.t_from_t1, &v.depth_t, &v.depth_t1) else { return Ok(None) };
        Ok(Some(ExactPair {
            a: tensor::batch(&[&v.t], Device::Cpu)?,
            b: tensor::batch(&[&v.t1], Device::Cpu)?,
            k: k_tensor(&k, Kind::Float).unsqueeze(0),
            t1_from_t: pose_tensor(&p.inverse(), Kind::Float),
            t_from_t1: pose_tensor(&p, Kind::Float),
            inv_t: inverse_depth(d0, 1.0),
            inv_t1: inverse_depth(d1, 1.0),
        }))
    }

    /// The SfM loss (no smoothness) with the true poses and K at inverse depths `i0`, `i1`
    /// (1×1×H×W, any scale consistent with metres).
    pub fn loss(&self, cfg: &coudepth::Config, i0: &Tensor, i1: &Tensor) -> f64 {
        let l = tch::no_grad(|| {
            coudepth::loss::sfm::sfm_loss(&self.a, &self.b, i0, i1, &self.k, &self.t1_from_t, &self.t_from_t1, &cfg.loss, 0.0, false, 1.0)
        });
        l.total.double_value(&[])
    }
}

/// Mean and population standard deviation (0, 0 when empty).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    coudepth::stats::mean_var(v).map(|(m, var)| (m, var.sqrt())).unwrap_or((0.0, 0.0))
}

/// The SfM run named by the first command-line argument, with the `key=value` arguments after
/// it applied to its config; `usage` is the error when the run is missing or not SfM.
pub fn sfm_run_from_args(usage: &str) -> Result<(coudepth::Config, Learner), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let run = RunDir::new(args.first().ok_or(usage)?);
    let mut cfg = run.config()?;
    for s in &args[1..] {
        cfg.set(s)?;
    }
    let learner = run.learner(&cfg)?;
    if !matches!(learner, Learner::Sfm(_)) {
        return Err(format!("{usage}: an SfM run").into());
    }
    Ok((cfg, learner))
}

/// `n` of group `g`'s pre-training samples, evenly spread over its pre-training split.
pub fn pretraining_sample(cfg: &coudepth::Config, g: Group, n: usize) -> coudepth::Result<Vec<Sample>> {
    let train = coudepth::data::groups::split_samples(cfg, g, Split::Pretrain)?;
    let step = (train.len() / n.max(1)).max(1);
    Ok(train.into_iter().step_by(step).take(n).collect())
}
