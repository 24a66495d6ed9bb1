//! The Middlebury 2006 "Aloe" check: disparity error (EPE, bad-N px) of the left view after a
//! short self-supervised adaptation on the pair itself, next to the zero-adaptation number.
//! Layout: `aloeL.jpg`, `aloeR.jpg`, `aloeGT.png` (8-bit left disparity in pixels, 0 = unknown).

use crate::data::io;
use crate::data::sample::Frame;
use crate::data::tensor;
use crate::error::{Error, Result};
use crate::train::{Adam, StereoLearner};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::{Device, Kind};

/// Disparity errors in full-resolution pixels over pixels with known ground truth.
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
}

/// The pair and its ground truth.
pub struct Aloe {
    /// Left image (full resolution).
    pub left: Frame,
    /// Right image.
    pub right: Frame,
    /// Left disparity in pixels (0 = unknown), full resolution, row-major.
    pub gt: Vec<f32>,
}

impl Aloe {
    /// Loads the pair from `dir`.
    pub fn load(dir: &Path) -> Result<Aloe> {
        let left = io::load_rgb(&dir.join("aloeL.jpg"))?;
        let rp = dir.join("aloeR.jpg");
        let right = io::load_rgb(&rp)?;
        if (right.width, right.height) != (left.width, left.height) {
            return Err(Error::data(
                &rp,
                format!("{}x{}, the left view aloeL.jpg is {}x{}", right.width, right.height, left.width, left.height),
            ));
        }
        let gp = dir.join("aloeGT.png");
        let g = io::load_depth_png16(&gp, 1.0)?;
        if (g.width, g.height) != (left.width, left.height) {
            return Err(Error::data(&gp, format!("{}x{}, the left view aloeL.jpg is {}x{}", g.width, g.height, left.width, left.height)));
        }
        if !g.data.iter().any(|&d| d > 0.0) {
            return Err(Error::data(&gp, "no pixel with known disparity (all 0)"));
        }
        Ok(Aloe { left, right, gt: g.data })
    }

    /// Errors of a left-view disparity given as a fraction of the width at any resolution
    /// (1×1×h×w), compared at full resolution.
    pub fn errors(&self, disp_frac: &tch::Tensor) -> Result<DispErrors> {
        let (w, h) = (self.left.width as i64, self.left.height as i64);
        let d = disp_frac.upsample_bilinear2d([h, w], false, None, None) * w as f64;
        let d = Vec::<f32>::try_from(d.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))?;
        let mut e = DispErrors::default();
        let mut n = 0.0;
        for (p, g) in d.iter().zip(&self.gt) {
            if *g <= 0.0 {
                continue;
            }
            let err = (*p as f64 - *g as f64).abs();
            e.epe += err;
            e.bad1 += (err > 1.0) as u8 as f64;
            e.bad2 += (err > 2.0) as u8 as f64;
            e.bad3 += (err > 3.0) as u8 as f64;
            n += 1.0;
        }
        if n == 0.0 {
            return Err(Error::Training("no pixel with known disparity".into()));
        }
        Ok(DispErrors { epe: e.epe / n, bad1: e.bad1 / n, bad2: e.bad2 / n, bad3: e.bad3 / n })
    }
}

/// Result of the check.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AdaptReport {
    /// Network input resolution (H, W).
    pub resolution: (u32, u32),
    /// Errors before adaptation.
    pub before: DispErrors,
    /// Errors after adaptation.
    pub after: DispErrors,
    /// Adaptation steps.
    pub steps: usize,
    /// Stereo loss before and after.
    pub loss_before: f64,
    /// Stereo loss after.
    pub loss_after: f64,
}

/// Adapts `learner` on the pair for `steps` Adam steps (alternating the pair and its mirrored,
/// swapped twin, so that both disparity grids are trained), at `height` × `width`.
pub fn adapt_and_measure(learner: &StereoLearner, aloe: &Aloe, height: u32, width: u32, steps: usize, lr: f64) -> Result<AdaptReport> {
    let l = tensor::batch(&[&aloe.left.resized(width, height)], learner.device)?;
    let r = tensor::batch(&[&aloe.right.resized(width, height)], learner.device)?;
    let measure = |lr_: &StereoLearner| -> Result<(DispErrors, f64)> {
        let d = tch::no_grad(|| lr_.disparity_left(&l, &r, false));
        let loss = tch::no_grad(|| {
            let disp = lr_.disparity(&l, &r, false);
            crate::loss::stereo::stereo_loss(&l, &r, &disp, &lr_.loss_cfg).total.double_value(&[])
        });
        Ok((aloe.errors(&d)?, loss))
    };
    let (before, loss_before) = measure(learner)?;
    let mut opt = Adam::new(&learner.vs, lr, 0.9, 0.999);
    let (lf, rf) = (r.flip([3]), l.flip([3]));
    for i in 0..steps {
        opt.zero_grad();
        let loss = if i % 2 == 0 { learner.loss(&l, &r) } else { learner.loss(&lf, &rf) };
        loss.total.backward();
        opt.step();
    }
    let (after, loss_after) = measure(learner)?;
    Ok(AdaptReport { resolution: (height, width), before, after, steps, loss_before, loss_after })
}
