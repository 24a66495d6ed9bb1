//! Standard stereo benchmarks: disparity errors of the left view (EPE, bad-N px, KITTI's D1)
//! before and after a short self-supervised adaptation on the benchmark's own pairs.
//!
//! Layouts read (found by their files):
//! - Middlebury 2006 "Aloe": `aloeL.jpg`, `aloeR.jpg`, `aloeGT.png` (8-bit left disparity in
//!   pixels, 0 = unknown);
//! - Middlebury 2014 / 2021: `im0.png`, `im1.png`, `disp0.pfm` (or `disp0GT.pfm`; float left
//!   disparity in pixels, ∞ = unknown), `calib.txt` (`cam0=[f 0 cx; 0 f cy; 0 0 1]`, `doffs`,
//!   `baseline` in mm: depth = f·B / (d + doffs)); a folder of such scene folders is a set;
//! - KITTI 2015 stereo: `image_2/NNNNNN_10.png`, `image_3/NNNNNN_10.png`,
//!   `disp_occ_0/NNNNNN_10.png` (uint16, disparity · 256, 0 = unknown), under the root or its
//!   `training/`.

use crate::config::LrSchedule;
use crate::data::io;
use crate::data::sample::Frame;
use crate::data::tensor;
use crate::error::{Error, Result};
use crate::train::pretrain::lr_at;
use crate::train::{Adam, StereoLearner};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{Device, Kind};

/// Disparity errors in native-resolution pixels over pixels with known ground truth.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct DispErrors {
    /// Mean absolute disparity error, pixels.
    pub epe: f64,
    /// Fraction with error > 1 px.
    pub bad1: f64,
    /// Fraction with error > 2 px.
    pub bad2: f64,
    /// Fraction with error > 3 px.
    pub bad3: f64,
    /// KITTI 2015's D1: fraction with error > 3 px and > 5 % of the true disparity.
    #[serde(default)]
    pub d1: f64,
    /// Pixels with known ground truth the errors are over.
    #[serde(default)]
    pub pixels: u64,
}

impl DispErrors {
    /// The pixel-weighted mean of several pairs' errors.
    pub fn pooled(all: &[DispErrors]) -> DispErrors {
        let n: u64 = all.iter().map(|e| e.pixels).sum();
        if n == 0 {
            return DispErrors::default();
        }
        let w = |f: fn(&DispErrors) -> f64| all.iter().map(|e| f(e) * e.pixels as f64).sum::<f64>() / n as f64;
        DispErrors { epe: w(|e| e.epe), bad1: w(|e| e.bad1), bad2: w(|e| e.bad2), bad3: w(|e| e.bad3), d1: w(|e| e.d1), pixels: n }
    }
}

/// Middlebury's calibration of a pair (`calib.txt`), in pixels and millimetres.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct MiddleburyCalib {
    /// Focal length, pixels.
    pub f: f64,
    /// Baseline, millimetres.
    pub baseline_mm: f64,
    /// x-difference of the principal points, pixels: depth = f·B / (d + doffs).
    pub doffs: f64,
}

impl MiddleburyCalib {
    /// Parses `calib.txt` (`key=value` lines; `cam0=[f 0 cx; 0 f cy; 0 0 1]`); errors name the file.
    pub fn parse(text: &str, path: &Path) -> Result<MiddleburyCalib> {
        let get = |key: &str| text.lines().find_map(|l| l.trim().strip_prefix(key).and_then(|r| r.strip_prefix('=')).map(str::trim));
        let num = |key: &str| -> Result<f64> {
            get(key).and_then(|v| v.parse::<f64>().ok()).ok_or_else(|| Error::data(path, format!("no numeric `{key}=` line")))
        };
        let cam0 = get("cam0").ok_or_else(|| Error::data(path, "no `cam0=[...]` line"))?;
        let f = cam0
            .trim_start_matches('[')
            .split(|c: char| c.is_whitespace() || c == ';')
            .find(|t| !t.is_empty())
            .and_then(|t| t.parse::<f64>().ok())
            .ok_or_else(|| Error::data(path, "cam0: no focal length"))?;
        let c = MiddleburyCalib { f, baseline_mm: num("baseline")?, doffs: num("doffs")? };
        if !(c.f > 0.0 && c.baseline_mm > 0.0 && c.doffs.is_finite()) {
            return Err(Error::data(path, format!("implausible calibration {c:?}")));
        }
        Ok(c)
    }

    /// Depth in millimetres of a disparity `d` in pixels (at the calibration's resolution).
    pub fn depth_mm(&self, d: f64) -> f64 {
        self.f * self.baseline_mm / (d + self.doffs)
    }
}

/// One rectified pair and its left-view ground truth, at native resolution.
pub struct StereoPair {
    /// A name for tables (scene or frame).
    pub name: String,
    /// Left image.
    pub left: Frame,
    /// Right image.
    pub right: Frame,
    /// Left disparity in pixels, row-major; 0 or non-finite = unknown.
    pub gt: Vec<f32>,
    /// Calibration, when the layout has one (Middlebury 2014).
    pub calib: Option<MiddleburyCalib>,
}

fn same_size(a: &Frame, b: &Frame, bp: &Path, ap_name: &str) -> Result<()> {
    if (a.width, a.height) != (b.width, b.height) {
        return Err(Error::data(bp, format!("{}x{}, the left view {ap_name} is {}x{}", b.width, b.height, a.width, a.height)));
    }
    Ok(())
}

fn checked_gt(gt: Vec<f32>, (w, h): (u32, u32), left: &Frame, gp: &Path, left_name: &str) -> Result<Vec<f32>> {
    if (w, h) != (left.width, left.height) {
        return Err(Error::data(gp, format!("{w}x{h}, the left view {left_name} is {}x{}", left.width, left.height)));
    }
    if !gt.iter().any(|&d| d.is_finite() && d > 0.0) {
        return Err(Error::data(gp, "no pixel with known disparity (all 0 or unknown)"));
    }
    Ok(gt)
}

impl StereoPair {
    /// The Middlebury 2006 Aloe layout in `dir`.
    pub fn load_aloe(dir: &Path) -> Result<StereoPair> {
        let left = io::load_rgb(&dir.join("aloeL.jpg"))?;
        let rp = dir.join("aloeR.jpg");
        let right = io::load_rgb(&rp)?;
        same_size(&left, &right, &rp, "aloeL.jpg")?;
        let gp = dir.join("aloeGT.png");
        let g = io::load_depth_png16(&gp, 1.0)?;
        let gt = checked_gt(g.data, (g.width, g.height), &left, &gp, "aloeL.jpg")?;
        Ok(StereoPair { name: "Middlebury 2006 Aloe".into(), left, right, gt, calib: None })
    }

    /// One Middlebury 2014 / 2021 scene folder.
    pub fn load_middlebury(dir: &Path) -> Result<StereoPair> {
        let left = io::load_rgb(&dir.join("im0.png"))?;
        let rp = dir.join("im1.png");
        let right = io::load_rgb(&rp)?;
        same_size(&left, &right, &rp, "im0.png")?;
        let gp = ["disp0.pfm", "disp0GT.pfm"]
            .iter()
            .map(|n| dir.join(n))
            .find(|p| p.exists())
            .ok_or_else(|| Error::data(dir, "no disp0.pfm (or disp0GT.pfm): the ground truth of im0.png"))?;
        let (w, h, d) = io::load_pfm(&gp)?;
        let gt = checked_gt(d, (w, h), &left, &gp, "im0.png")?;
        let cp = dir.join("calib.txt");
        let calib = if cp.exists() {
            Some(MiddleburyCalib::parse(&std::fs::read_to_string(&cp).map_err(|e| Error::io(&cp, e))?, &cp)?)
        } else {
            None
        };
        let scene = dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        Ok(StereoPair { name: format!("Middlebury {scene}"), left, right, gt, calib })
    }

    /// Pair `stem` (`000000_10`) of a KITTI 2015 stereo folder (`image_2`, `image_3`, `disp_occ_0`).
    pub fn load_kitti2015(dir: &Path, stem: &str) -> Result<StereoPair> {
        let lp = dir.join("image_2").join(format!("{stem}.png"));
        let left = io::load_rgb(&lp)?;
        let rp = dir.join("image_3").join(format!("{stem}.png"));
        let right = io::load_rgb(&rp)?;
        same_size(&left, &right, &rp, "image_2")?;
        let gp = dir.join("disp_occ_0").join(format!("{stem}.png"));
        let g = io::load_depth_png16(&gp, 256.0)?;
        let gt = checked_gt(g.data, (g.width, g.height), &left, &gp, "image_2")?;
        Ok(StereoPair { name: format!("KITTI 2015 {stem}"), left, right, gt, calib: None })
    }

    /// Errors of a left-view disparity given as a fraction of the width at any resolution
    /// (1×1×h×w), compared at native resolution.
    pub fn errors(&self, disp_frac: &tch::Tensor) -> Result<DispErrors> {
        let (w, h) = (self.left.width as i64, self.left.height as i64);
        let d = disp_frac.upsample_bilinear2d([h, w], false, None, None) * w as f64;
        let d = Vec::<f32>::try_from(d.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))?;
        let mut e = DispErrors::default();
        let mut n = 0u64;
        for (p, g) in d.iter().zip(&self.gt) {
            if !(g.is_finite() && *g > 0.0) {
                continue;
            }
            let err = (*p as f64 - *g as f64).abs();
            e.epe += err;
            e.bad1 += (err > 1.0) as u8 as f64;
            e.bad2 += (err > 2.0) as u8 as f64;
            e.bad3 += (err > 3.0) as u8 as f64;
            e.d1 += (err > 3.0 && err > 0.05 * *g as f64) as u8 as f64;
            n += 1;
        }
        if n == 0 {
            return Err(Error::Training(format!("{}: no pixel with known disparity", self.name)));
        }
        let k = n as f64;
        Ok(DispErrors { epe: e.epe / k, bad1: e.bad1 / k, bad2: e.bad2 / k, bad3: e.bad3 / k, d1: e.d1 / k, pixels: n })
    }
}

/// Which layout a benchmark folder has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Layout {
    /// Middlebury 2006 Aloe files.
    Aloe,
    /// One Middlebury 2014 / 2021 scene.
    Middlebury,
    /// A folder of Middlebury 2014 / 2021 scenes.
    MiddleburySet,
    /// KITTI 2015 stereo.
    Kitti2015,
}

/// Finds the layout of `root` (see the module documentation) and, for KITTI 2015, the folder
/// holding `image_2` (the root or its `training/`).
pub fn detect(root: &Path) -> Result<(Layout, PathBuf)> {
    if root.join("aloeL.jpg").exists() {
        return Ok((Layout::Aloe, root.to_path_buf()));
    }
    if root.join("im0.png").exists() {
        return Ok((Layout::Middlebury, root.to_path_buf()));
    }
    for d in [root.to_path_buf(), root.join("training")] {
        if d.join("image_2").is_dir() && d.join("disp_occ_0").is_dir() {
            return Ok((Layout::Kitti2015, d));
        }
    }
    let scenes = std::fs::read_dir(root).map_err(|e| Error::io(root, e))?.flatten().any(|e| e.path().join("im0.png").exists());
    if scenes {
        return Ok((Layout::MiddleburySet, root.to_path_buf()));
    }
    Err(Error::data(
        root,
        "no stereo benchmark here: expected aloeL.jpg (Middlebury 2006), im0.png + disp0.pfm (Middlebury 2014/2021, or a folder of such scenes) or image_2/ + disp_occ_0/ (KITTI 2015, or under training/)",
    ))
}

/// Loads the pairs of the benchmark at `root` (at most `max_pairs`, in name order; 0 = all).
pub fn load(root: &Path, max_pairs: usize) -> Result<Vec<StereoPair>> {
    let (layout, dir) = detect(root)?;
    let cap = if max_pairs == 0 { usize::MAX } else { max_pairs };
    match layout {
        Layout::Aloe => Ok(vec![StereoPair::load_aloe(&dir)?]),
        Layout::Middlebury => Ok(vec![StereoPair::load_middlebury(&dir)?]),
        Layout::MiddleburySet => {
            let mut scenes: Vec<PathBuf> = std::fs::read_dir(&dir)
                .map_err(|e| Error::io(&dir, e))?
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.join("im0.png").exists())
                .collect();
            scenes.sort();
            scenes.iter().take(cap).map(|s| StereoPair::load_middlebury(s)).collect()
        }
        Layout::Kitti2015 => {
            let gt = dir.join("disp_occ_0");
            let mut stems: Vec<String> = std::fs::read_dir(&gt)
                .map_err(|e| Error::io(&gt, e))?
                .flatten()
                .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".png")).map(str::to_string))
                .collect();
            stems.sort();
            if stems.is_empty() {
                return Err(Error::data(&gt, "no ground-truth disparity PNGs"));
            }
            stems.iter().take(cap).map(|s| StereoPair::load_kitti2015(&dir, s)).collect()
        }
    }
}

/// The native resolution (W, H) rounded to the nearest multiples of 32 (at least
/// [`crate::model::MIN_INPUT_SIDE`]): the default network input of a benchmark.
pub fn default_size(width: u32, height: u32) -> (u32, u32) {
    let r = |x: u32| ((((x as f64) / 32.0).round() as u32) * 32).max(crate::model::MIN_INPUT_SIDE);
    (r(width), r(height))
}

/// Result of the check.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AdaptReport {
    /// What was evaluated: the benchmark and its pairs.
    #[serde(default)]
    pub benchmark: String,
    /// Native resolution (W, H) of the first pair.
    #[serde(default)]
    pub native: (u32, u32),
    /// Pairs evaluated.
    #[serde(default)]
    pub pairs: usize,
    /// Network input resolution (H, W).
    pub resolution: (u32, u32),
    /// Errors before adaptation (pooled over the pairs' known pixels).
    pub before: DispErrors,
    /// Errors after adaptation.
    pub after: DispErrors,
    /// Adaptation steps.
    pub steps: usize,
    /// Mean stereo loss over the pairs, before.
    pub loss_before: f64,
    /// Mean stereo loss over the pairs, after.
    pub loss_after: f64,
    /// The errors on the way (with `every`: after every `every` steps, the last at `steps`).
    #[serde(default)]
    pub progress: Vec<AdaptPoint>,
}

/// The errors after some of the adaptation steps.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct AdaptPoint {
    /// Adaptation steps taken.
    pub steps: usize,
    /// Errors after them (pooled over the pairs' known pixels).
    pub errors: DispErrors,
    /// Mean stereo loss over the pairs after them.
    pub loss: f64,
}

/// Adapts `learner` on the pairs for `steps` Adam steps at rate `lr` under `schedule` (as
/// pre-training's `lr_at`, over the `steps`), cycling through the pairs and alternating each pair
/// and its mirrored, swapped twin so that both disparity grids are trained, at `height` ×
/// `width`, and measures the errors before and after; with `every = Some(k)` also
/// after every k steps on the way (`progress`; measuring leaves the networks as they are, so
/// the adaptation is the same with or without it).
#[allow(clippy::too_many_arguments)]
pub fn adapt_and_measure(
    learner: &StereoLearner,
    pairs: &[StereoPair],
    height: u32,
    width: u32,
    steps: usize,
    lr: f64,
    schedule: LrSchedule,
    every: Option<usize>,
) -> Result<AdaptReport> {
    let first = pairs.first().ok_or_else(|| Error::Training("no stereo pair to adapt on".into()))?;
    if every == Some(0) {
        return Err(Error::config("--adapt-every", "must be at least 1 step"));
    }
    let mut inputs = Vec::with_capacity(pairs.len());
    for p in pairs {
        let l = tensor::batch(&[&p.left.resized(width, height)], learner.device)?;
        let r = tensor::batch(&[&p.right.resized(width, height)], learner.device)?;
        inputs.push((l, r));
    }
    let measure = |lr_: &StereoLearner| -> Result<(DispErrors, f64)> {
        let mut errs = Vec::with_capacity(pairs.len());
        let mut loss = 0.0;
        for (p, (l, r)) in pairs.iter().zip(&inputs) {
            let d = tch::no_grad(|| lr_.disparity_left(l, r, false));
            errs.push(p.errors(&d)?);
            loss += tch::no_grad(|| {
                let disp = lr_.disparity(l, r, false);
                crate::loss::stereo::stereo_loss(l, r, &disp, &lr_.loss_cfg).total.double_value(&[])
            });
        }
        Ok((DispErrors::pooled(&errs), loss / pairs.len() as f64))
    };
    let (before, loss_before) = measure(learner)?;
    let mut opt = Adam::new(&learner.vs, lr, 0.9, 0.999);
    let mut progress = Vec::new();
    for i in 0..steps {
        let (l, r) = &inputs[(i / 2) % inputs.len()];
        opt.lr = lr_at(schedule, lr, i, steps);
        opt.zero_grad();
        let loss = if i % 2 == 0 { learner.loss(l, r) } else { learner.loss(&r.flip([3]), &l.flip([3])) };
        loss.total.backward();
        opt.step();
        if every.is_some_and(|k| (i + 1) % k == 0 && i + 1 < steps) {
            let (errors, loss) = measure(learner)?;
            // A long adaptation (an hour at a native size on a CPU) shows its curve as it goes.
            tracing::info!(
                "adaptation: after {} of {steps} steps EPE {:.2} px, bad-3 {:.3}, stereo loss {loss:.4}",
                i + 1,
                errors.epe,
                errors.bad3
            );
            progress.push(AdaptPoint { steps: i + 1, errors, loss });
        }
    }
    let (after, loss_after) = measure(learner)?;
    if every.is_some() {
        progress.push(AdaptPoint { steps, errors: after, loss: loss_after });
    }
    let kind = match pairs.len() {
        1 => first.name.clone(),
        n => format!("{} … ({n} pairs)", first.name),
    };
    Ok(AdaptReport {
        benchmark: kind,
        native: (first.left.width, first.left.height),
        pairs: pairs.len(),
        resolution: (height, width),
        before,
        after,
        steps,
        loss_before,
        loss_after,
        progress,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_aloe(dir: &Path, right: (u32, u32), gt_value: u8) {
        image::RgbImage::from_pixel(40, 30, image::Rgb([90, 60, 30])).save(dir.join("aloeL.jpg")).unwrap();
        image::RgbImage::from_pixel(right.0, right.1, image::Rgb([90, 60, 30])).save(dir.join("aloeR.jpg")).unwrap();
        image::GrayImage::from_pixel(40, 30, image::Luma([gt_value])).save(dir.join("aloeGT.png")).unwrap();
    }

    /// A textured 96×64 pair whose right view is the left one shifted by 2 px.
    fn shifted_pair() -> StereoPair {
        let tex = |x: u32, y: u32| ((x * 37 + y * 101).wrapping_mul(2654435761) >> 9) as u8;
        let view = |shift: u32| {
            let mut f = Frame::new(96, 64);
            for y in 0..64 {
                for x in 0..96 {
                    let v = tex(x + shift, y);
                    let i = ((y * 96 + x) * 3) as usize;
                    f.data[i..i + 3].copy_from_slice(&[v, v.wrapping_mul(3), v.wrapping_add(90)]);
                }
            }
            f
        };
        StereoPair { name: "t".into(), left: view(0), right: view(2), gt: vec![2.0; 96 * 64], calib: None }
    }

    /// A new learner with `base`'s weights.
    fn copy_of(cfg: &crate::config::Config, base: &StereoLearner) -> StereoLearner {
        let mut l = StereoLearner::new(cfg, Device::Cpu).unwrap();
        l.vs.copy(&base.vs).unwrap();
        l
    }

    /// `steps` adaptation steps of `l` on `pair` at its 96×64 size, Adam at 1e-3.
    fn adapt(l: &StereoLearner, pair: &StereoPair, steps: usize, schedule: LrSchedule, every: Option<usize>) -> Result<AdaptReport> {
        adapt_and_measure(l, std::slice::from_ref(pair), 64, 96, steps, 1e-3, schedule, every)
    }

    /// The trainable weights of a learner, flattened into one vector.
    fn weights(l: &StereoLearner) -> tch::Tensor {
        tch::Tensor::cat(&l.vs.trainable_variables().iter().map(|t| t.detach().flatten(0, -1)).collect::<Vec<_>>(), 0)
    }

    #[test]
    fn the_step_schedule_takes_a_tenth_of_the_rate_in_the_last_quarter() {
        // `step` over 4 steps runs steps 0–2 at `lr` and step 3 at `lr`/10. Adam's update is
        // linear in the rate, and the first three steps are those of `constant`, so the last
        // step moves the weights exactly a tenth as far as constant's last step.
        let pair = shifted_pair();
        let cfg = crate::config::Config::tiny();
        tch::manual_seed(5);
        let base = StereoLearner::new(&cfg, Device::Cpu).unwrap();
        let run = |steps: usize, schedule: LrSchedule| {
            let l = copy_of(&cfg, &base);
            adapt(&l, &pair, steps, schedule, None).unwrap();
            weights(&l)
        };
        let w3 = run(3, LrSchedule::Constant);
        let constant = run(4, LrSchedule::Constant) - &w3;
        let step = run(4, LrSchedule::Step) - &w3;
        let size = constant.norm().double_value(&[]);
        assert!(size > 1e-4, "the last constant step moved the weights by only {size}");
        let off = (&step - &constant * 0.1).norm().double_value(&[]);
        assert!(off < 1e-3 * 0.1 * size, "step's last move is off a tenth of constant's by {off} (constant's {size})");
    }

    #[test]
    fn the_adaptation_trains_on_the_runs_loss_with_its_occlusion_mask() {
        // Any disparity above 0 sends the right view's last columns outside the left image,
        // so `loss.stereo_occlusion_mask` drops pixels and changes the gradient: an adaptation
        // that ignored the run's loss settings would move the weights the same with it on.
        let pair = shifted_pair();
        let mut cfg = crate::config::Config::tiny();
        tch::manual_seed(7);
        let base = StereoLearner::new(&cfg, Device::Cpu).unwrap();
        let plain = copy_of(&cfg, &base);
        cfg.loss.stereo_occlusion_mask = true;
        let masked = copy_of(&cfg, &base);
        for l in [&plain, &masked] {
            adapt(l, &pair, 1, LrSchedule::Constant, None).unwrap();
        }
        let moved = (weights(&plain) - weights(&base)).norm().double_value(&[]);
        let apart = (weights(&masked) - weights(&plain)).norm().double_value(&[]);
        assert!(moved > 1e-4, "one step moved the weights by only {moved}");
        assert!(apart > 1e-3 * moved, "the mask changed the step by {apart} only (the step itself {moved})");
    }

    #[test]
    fn progress_is_measured_on_the_way_and_leaves_the_adaptation_as_it_is() {
        let pair = shifted_pair();
        let cfg = crate::config::Config::tiny();
        tch::manual_seed(3);
        let plain = StereoLearner::new(&cfg, Device::Cpu).unwrap();
        let stepped = copy_of(&cfg, &plain);
        let p = adapt(&plain, &pair, 5, LrSchedule::Constant, None).unwrap();
        let s = adapt(&stepped, &pair, 5, LrSchedule::Constant, Some(2)).unwrap();
        assert!(p.progress.is_empty());
        // After steps 2 and 4, and the last point is the end (5 steps).
        assert_eq!(s.progress.iter().map(|x| x.steps).collect::<Vec<_>>(), vec![2, 4, 5]);
        assert_eq!((s.progress[2].errors, s.progress[2].loss), (s.after, s.loss_after));
        // Measuring on the way changes nothing: the same end, bit for bit.
        assert_eq!((s.before, s.after, s.loss_after), (p.before, p.after, p.loss_after));
        // The points are measurements of networks that moved.
        assert!(s.progress[0].loss != s.loss_before && s.progress[0].loss != s.loss_after, "{s:?}");
        let e = adapt(&stepped, &pair, 5, LrSchedule::Constant, Some(0)).unwrap_err().to_string();
        assert!(e.contains("--adapt-every"), "{e}");
    }

    #[test]
    fn load_errors_name_the_file_at_fault() {
        let d = tempfile::tempdir().unwrap();
        write_aloe(d.path(), (40, 30), 12);
        let a = StereoPair::load_aloe(d.path()).unwrap();
        assert_eq!(a.gt[0], 12.0);
        // A resized right view is the right view's fault, not the ground truth's.
        write_aloe(d.path(), (20, 15), 12);
        let e = StereoPair::load_aloe(d.path()).err().unwrap().to_string();
        assert!(e.contains("aloeR.jpg") && !e.contains("aloeGT.png") && e.contains("20x15"), "{e}");
        // A ground truth without a single known pixel names its file.
        write_aloe(d.path(), (40, 30), 0);
        let e = StereoPair::load_aloe(d.path()).err().unwrap().to_string();
        assert!(e.contains("aloeGT.png") && e.contains("no pixel with known disparity"), "{e}");
    }

    #[test]
    fn middlebury_calibration_gives_depth_from_disparity() {
        // Middlebury 2014 "Adirondack" calib.txt (its published values).
        let text = "cam0=[4161.221 0 1445.577; 0 4161.221 984.686; 0 0 1]\ncam1=[4161.221 0 1654.636; 0 4161.221 984.686; 0 0 1]\ndoffs=209.059\nbaseline=176.252\nwidth=2880\nheight=1988\nndisp=280\n";
        let c = MiddleburyCalib::parse(text, Path::new("calib.txt")).unwrap();
        assert_eq!((c.f, c.baseline_mm, c.doffs), (4161.221, 176.252, 209.059));
        // Z = f·B/(d + doffs): 100 px → 4161.221 · 176.252 / 309.059 mm, 2373.086 mm.
        assert!((c.depth_mm(100.0) - 2373.086).abs() < 1e-3, "{}", c.depth_mm(100.0));
        let e = MiddleburyCalib::parse("cam0=[1 0 0; 0 1 0; 0 0 1]\n", Path::new("x/calib.txt")).unwrap_err().to_string();
        assert!(e.contains("x/calib.txt") && e.contains("baseline"), "{e}");
    }

    #[test]
    fn errors_by_hand_and_layouts_are_found() {
        // 4×1 GT 10, 20, 0 (unknown), 100; a prediction of 10.5, 23, 7, 104 px (as width fractions).
        let f = Frame::new(4, 1);
        let p = StereoPair { name: "t".into(), left: f.clone(), right: f, gt: vec![10.0, 20.0, 0.0, 100.0], calib: None };
        let pred = tch::Tensor::from_slice(&[10.5f32, 23.0, 7.0, 104.0]).view([1, 1, 1, 4]) / 4.0;
        let e = p.errors(&pred).unwrap();
        // |err| = 0.5, 3, 4 over the three known pixels.
        assert!((e.epe - 7.5 / 3.0).abs() < 1e-5, "{e:?}");
        assert_eq!((e.bad1, e.bad2, e.bad3, e.pixels), (2.0 / 3.0, 2.0 / 3.0, 1.0 / 3.0, 3));
        // D1: 3 px at GT 20 is not > 3; 4 px at GT 100 is not > 5 %: none.
        assert_eq!(e.d1, 0.0);
        let pooled = DispErrors::pooled(&[e, DispErrors { epe: 1.0, pixels: 1, ..Default::default() }]);
        assert!((pooled.epe - (7.5 + 1.0) / 4.0).abs() < 1e-9);
        assert_eq!(default_size(1282, 1110), (1280, 1120));
        assert_eq!(default_size(1242, 375), (1248, 384));
        assert_eq!(default_size(10, 10), (64, 64));
        assert_eq!(default_size(100, 40), (96, 64));
        let d = tempfile::tempdir().unwrap();
        assert!(detect(d.path()).unwrap_err().to_string().contains("no stereo benchmark"));
        std::fs::create_dir_all(d.path().join("training/image_2")).unwrap();
        std::fs::create_dir_all(d.path().join("training/disp_occ_0")).unwrap();
        assert_eq!(detect(d.path()).unwrap(), (Layout::Kitti2015, d.path().join("training")));
    }
}
