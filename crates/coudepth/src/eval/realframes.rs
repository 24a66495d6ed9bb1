//! A sanity check of the geometry conventions on real images: the photometric error of warping a
//! reference frame into a target frame with ground-truth depth and pose, next to the no-motion
//! error and to the error with the SfM networks' predicted depth, pose and intrinsics.
//!
//! Layouts (as in `../shared/data`): RGB-D sequences `color/N.png`, `depth/N.png|.pgm`
//! (16-bit, metres = value / scale), `pose.txt` (`tx ty tz qx qy qz qw` = world_from_camera per
//! line); or plain ordered frames with no ground truth.

use crate::data::io;
use crate::data::sample::{DepthMap, Frame, VideoSample};
use crate::error::{Error, Result};
use crate::geometry::warp::{inside_image, k_tensor, pose_tensor, project_to_reference, sample_at_pixels};
use crate::geometry::{Intrinsics, Pose};
use crate::train::SfmLearner;
use serde::Serialize;
use std::path::Path;
use tch::{Device, Kind, Tensor};

/// Photometric errors of one pair, mean |I_t − warp(I_ref)| in 0..255 units over the pixels that
/// land inside the reference image (and have valid depth).
#[derive(Clone, Debug, Serialize)]
pub struct PairErrors {
    /// Pair name.
    pub pair: String,
    /// With ground-truth depth and pose (None without ground truth).
    pub gt: Option<f64>,
    /// With no motion (the reference as it is).
    pub no_motion: f64,
    /// With predicted depth, pose and intrinsics, at the network's input size (None without a
    /// network).
    pub predicted: Option<f64>,
    /// With no motion at the network's input size, the frames resized as for the prediction:
    /// the error `predicted` is to be compared with (None without a network).
    pub no_motion_at_input: Option<f64>,
    /// Fraction of pixels used by the ground-truth warp.
    pub gt_coverage: Option<f64>,
}

fn img(f: &Frame) -> Tensor {
    Tensor::from_slice(&f.data).view([f.height as i64, f.width as i64, 3]).permute([2, 0, 1]).unsqueeze(0).to_kind(Kind::Double)
}

/// Mean absolute error of `target` vs `reference` warped by `depth` (target's z, metres; 0 =
/// invalid) and `ref_from_target`, with intrinsics `k`; returns (error, coverage).
pub fn warp_error(target: &Frame, reference: &Frame, depth: &DepthMap, k: &Intrinsics, ref_from_target: &Pose) -> (f64, f64) {
    let (w, h) = (target.width as i64, target.height as i64);
    let z = Tensor::from_slice(&depth.data).view([1, 1, h, w]).to_kind(Kind::Double);
    let valid = z.gt(0.0).logical_and(&z.isfinite());
    let (uv, _) = project_to_reference(
        &z.nan_to_num(0.0, 0.0, 0.0).clamp_min(1e-3),
        &k_tensor(k, Kind::Double),
        &pose_tensor(ref_from_target, Kind::Double),
    );
    let (t, r) = (img(target), img(reference));
    let rec = sample_at_pixels(&r, &uv);
    let inside = inside_image(&uv, w, h, 0.0).logical_and(&valid);
    let m = inside.to_kind(Kind::Double);
    let n = m.sum(Kind::Double).double_value(&[]);
    let e = ((rec - &t).abs().mean_dim(1, true, Kind::Double) * &m).sum(Kind::Double).double_value(&[]) / n.max(1.0);
    (e, n / (w * h) as f64)
}

/// Mean |target − reference| over all pixels, 0..255.
pub fn no_motion_error(target: &Frame, reference: &Frame) -> f64 {
    (img(target) - img(reference)).abs().mean(Kind::Double).double_value(&[])
}

/// The error with the SfM networks' prediction for the pair, at the network's resolution
/// (`width` × `height`): predicted (unscaled) depth of the target, pose and intrinsics.
pub fn predicted_error(l: &SfmLearner, target: &Frame, reference: &Frame, width: u32, height: u32) -> Result<f64> {
    let (t, r) = (target.resized(width, height), reference.resized(width, height));
    let v = VideoSample {
        t: t.clone(),
        t1: r.clone(),
        depth_t: None,
        depth_t1: None,
        k: None,
        t_from_t1: None,
        domain: String::new(),
        id: String::new(),
    };
    let depth = l.predict_depth(&v, None)?;
    let a = crate::data::tensor::batch(&[&t], l.device)?;
    let b = crate::data::tensor::batch(&[&r], l.device)?;
    let (t1_from_t, _, k) = tch::no_grad(|| l.poses(&a, &b, false));
    let m: Vec<f64> = Vec::<f64>::try_from(t1_from_t.to_device(Device::Cpu).to_kind(Kind::Double).flatten(0, -1))?;
    let pose = Pose::from_3x4(&m.as_slice().try_into().map_err(|_| Error::Training("pose net returned a malformed pose".into()))?);
    let kk = Intrinsics {
        fx: k.double_value(&[0, 0, 0]),
        fy: k.double_value(&[0, 1, 1]),
        cx: k.double_value(&[0, 0, 2]),
        cy: k.double_value(&[0, 1, 2]),
        width,
        height,
    };
    Ok(warp_error(&t, &r, &depth, &kk, &pose).0)
}

/// The SfM networks adapted online on a sequence's own frames, as `coudepth online` and
/// `coudepth stream` learn from a camera: `steps` Adam steps (learning rate `lr`, β1 0.9,
/// β2 0.999) of the SfM loss (METHOD.md §2.3, smoothness weight `smooth`) on the frames
/// resized to `size` (W, H), one consecutive pair (i, i+1) a step, cycling through the pairs
/// in order. The networks must learn K and the pose (`model.learn_intrinsics`,
/// `model.learn_pose`): these frames carry neither.
/// Returns the mean loss over the pairs (inference mode, so measuring changes nothing) before
/// and after.
pub fn adapt_on_frames(l: &SfmLearner, frames: &[Frame], size: (u32, u32), steps: usize, lr: f64, smooth: f64) -> Result<(f64, f64)> {
    if !l.learn_intrinsics || !l.learn_pose {
        return Err(Error::config(
            "model.learn_intrinsics / model.learn_pose",
            "adapting on real frames needs both learned: the frames carry no intrinsics or poses",
        ));
    }
    if frames.len() < 2 {
        return Err(Error::Training(format!("adapting on real frames needs at least 2 frames, got {}", frames.len())));
    }
    let (w, h) = size;
    let x: Vec<Tensor> = frames.iter().map(|f| crate::data::tensor::batch(&[&f.resized(w, h)], l.device)).collect::<Result<_>>()?;
    let mean_loss = || -> Result<f64> {
        let mut sum = 0.0;
        for i in 0..x.len() - 1 {
            sum += tch::no_grad(|| l.forward_t(&x[i], &x[i + 1], None, None, None, None, smooth, false))?.loss.total.double_value(&[]);
        }
        Ok(sum / (x.len() - 1) as f64)
    };
    let before = mean_loss()?;
    let mut opt = crate::train::Adam::new(&l.vs, lr, 0.9, 0.999);
    for s in 0..steps {
        let i = s % (x.len() - 1);
        opt.zero_grad();
        l.forward_t(&x[i], &x[i + 1], None, None, None, None, smooth, true)?.loss.total.backward();
        opt.step();
    }
    Ok((before, mean_loss()?))
}

/// How an RGB-D camera's files read: depth units and colour intrinsics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RgbdCamera {
    /// Depth PNG value per metre.
    pub depth_scale: f32,
    /// fx, fy, cx, cy of the colour image, pixels (fy < 0 for a y-up image convention).
    pub fxfycxcy: [f64; 4],
}

impl RgbdCamera {
    /// A Kinect v1 as in TUM RGB-D / slambook2 (`../shared/data/slambook2_rgbd_kinect`): depth
    /// in millimetres, the colour camera's factory intrinsics at 640×480.
    pub const KINECT: RgbdCamera = RgbdCamera { depth_scale: 1000.0, fxfycxcy: [518.0, 519.0, 325.5, 253.5] };
    /// ICL-NUIM's synthetic living room: depth in 1/5000 m; its published fy is negative (the
    /// renderer's y axis points up).
    pub const ICL_NUIM: RgbdCamera = RgbdCamera { depth_scale: 5000.0, fxfycxcy: [481.2, -480.0, 319.5, 239.5] };
}

/// An RGB-D sequence in the layout above.
pub struct RgbdSequence {
    /// Colour frames.
    pub color: Vec<Frame>,
    /// Depth maps, metres.
    pub depth: Vec<DepthMap>,
    /// world_from_camera per frame.
    pub poses: Vec<Pose>,
    /// Intrinsics at the colour resolution.
    pub k: Intrinsics,
}

impl RgbdSequence {
    /// Loads frames 1..=n of `dir` as read by `camera` (depth units, intrinsics).
    pub fn load(dir: &Path, camera: &RgbdCamera) -> Result<RgbdSequence> {
        let (scale, fxfycxcy) = (camera.depth_scale, camera.fxfycxcy);
        let pp = dir.join("pose.txt");
        let text = std::fs::read_to_string(&pp).map_err(|e| Error::io(&pp, e))?;
        let mut poses = Vec::new();
        for (i, l) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#')) {
            let v: std::result::Result<Vec<f64>, _> = l.split_whitespace().map(str::parse).collect();
            let v = v.map_err(|e| Error::data(&pp, format!("line {}: {e}", i + 1)))?;
            if v.len() != 7 {
                return Err(Error::data(&pp, format!("line {}: expected tx ty tz qx qy qz qw", i + 1)));
            }
            poses.push(Pose::from_quaternion([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]]));
        }
        let mut color = Vec::new();
        let mut depth = Vec::new();
        for i in 1..=poses.len() {
            color.push(io::load_rgb(&dir.join("color").join(format!("{i}.png")))?);
            let dp = ["png", "pgm"].iter().map(|e| dir.join("depth").join(format!("{i}.{e}"))).find(|p| p.exists());
            let dp = dp.ok_or_else(|| Error::data(dir.join("depth"), format!("no depth for frame {i}")))?;
            depth.push(io::load_depth_png16(&dp, scale)?);
        }
        let (w, h) = color.first().map(|f| (f.width, f.height)).unwrap_or((0, 0));
        let [fx, fy, cx, cy] = fxfycxcy;
        Ok(RgbdSequence { color, depth, poses, k: Intrinsics { fx, fy, cx, cy, width: w, height: h } })
    }

    /// Errors for the consecutive pairs (i, i+1), target i, reference i+1.
    pub fn pair_errors(&self, learner: Option<(&SfmLearner, u32, u32)>) -> Result<Vec<PairErrors>> {
        let mut out = Vec::new();
        for i in 0..self.color.len().saturating_sub(1) {
            let ref_from_target = self.poses[i + 1].inverse().compose(&self.poses[i]);
            let (e, cov) = warp_error(&self.color[i], &self.color[i + 1], &self.depth[i], &self.k, &ref_from_target);
            let (predicted, no_motion_at_input) = match learner {
                Some((l, w, h)) => (
                    Some(predicted_error(l, &self.color[i], &self.color[i + 1], w, h)?),
                    Some(no_motion_error(&self.color[i].resized(w, h), &self.color[i + 1].resized(w, h))),
                ),
                None => (None, None),
            };
            out.push(PairErrors {
                pair: format!("{}->{}", i + 2, i + 1),
                gt: Some(e),
                no_motion: no_motion_error(&self.color[i], &self.color[i + 1]),
                predicted,
                no_motion_at_input,
                gt_coverage: Some(cov),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Config, Mode};
    use crate::data::synthetic::{Domain, Sequence};
    use crate::train::Learner;

    fn sfm_learner(learn_intrinsics: bool) -> SfmLearner {
        let mut cfg = Config::tiny();
        cfg.mode = Mode::Sfm;
        cfg.model.learn_intrinsics = learn_intrinsics;
        crate::rng::seed_torch(5);
        match Learner::new(&cfg, Device::Cpu).unwrap() {
            Learner::Sfm(l) => l,
            Learner::Stereo(_) => unreachable!(),
        }
    }

    /// Adapting on a sequence's own frames trains the networks on them: the SfM loss on the
    /// pairs, measured in inference mode before and after, goes down; networks that take K or
    /// poses from the data are refused (real frames carry neither).
    #[test]
    fn adapting_on_frames_lowers_their_loss_and_needs_learned_k_and_pose() {
        let seq = Sequence::new(Domain::parse("city").unwrap(), 2, 8);
        let frames: Vec<Frame> = (0..4).map(|i| seq.video(i, 96, 64).t).collect();
        let l = sfm_learner(true);
        let (before, after) = adapt_on_frames(&l, &frames, (96, 64), 40, 1e-3, 0.1).unwrap();
        assert!(before.is_finite() && after < before, "loss {before} -> {after}");
        // Measuring alone changes nothing: zero steps give the same loss twice.
        let (a, b) = adapt_on_frames(&l, &frames, (96, 64), 0, 1e-3, 0.1).unwrap();
        assert_eq!(a, b);
        let e = adapt_on_frames(&sfm_learner(false), &frames, (96, 64), 1, 1e-3, 0.1).unwrap_err().to_string();
        assert!(e.contains("model.learn_intrinsics"), "{e}");
        assert!(adapt_on_frames(&l, &frames[..1], (96, 64), 1, 1e-3, 0.1).is_err());
    }
}
