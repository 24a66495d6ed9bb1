//! Depth metrics (METHOD.md §5): AbsRel, SqRel, RMSE, RMSE-log, δ<1.25, δ<1.25², δ<1.25³,
//! computed per frame over valid pixels, then averaged over frames.

use crate::data::sample::DepthMap;
use serde::{Deserialize, Serialize};

/// The seven standard depth metrics of one frame (or their mean over frames).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// mean(|d − g| / g).
    pub abs_rel: f64,
    /// mean((d − g)² / g).
    pub sq_rel: f64,
    /// sqrt(mean((d − g)²)), metres.
    pub rmse: f64,
    /// sqrt(mean((log d − log g)²)).
    pub rmse_log: f64,
    /// Fraction with max(d/g, g/d) < 1.25.
    pub a1: f64,
    /// … < 1.25².
    pub a2: f64,
    /// … < 1.25³.
    pub a3: f64,
}

impl Metrics {
    /// Metrics over paired predictions and ground truths (both metres, both valid, > 0).
    pub fn compute(pred: &[f64], gt: &[f64]) -> Option<Metrics> {
        let n = pred.len().min(gt.len());
        if n == 0 {
            return None;
        }
        let mut m = Metrics::default();
        for (&d, &g) in pred.iter().zip(gt) {
            let th = (d / g).max(g / d);
            m.a1 += (th < 1.25) as u8 as f64;
            m.a2 += (th < 1.25 * 1.25) as u8 as f64;
            m.a3 += (th < 1.25 * 1.25 * 1.25) as u8 as f64;
            m.abs_rel += (d - g).abs() / g;
            m.sq_rel += (d - g).powi(2) / g;
            m.rmse += (d - g).powi(2);
            m.rmse_log += (d.ln() - g.ln()).powi(2);
        }
        let nf = n as f64;
        Some(Metrics {
            abs_rel: m.abs_rel / nf,
            sq_rel: m.sq_rel / nf,
            rmse: (m.rmse / nf).sqrt(),
            rmse_log: (m.rmse_log / nf).sqrt(),
            a1: m.a1 / nf,
            a2: m.a2 / nf,
            a3: m.a3 / nf,
        })
    }

    /// Mean over frames.
    pub fn mean(all: &[Metrics]) -> Option<Metrics> {
        if all.is_empty() {
            return None;
        }
        let n = all.len() as f64;
        let mut m = Metrics::default();
        for x in all {
            m.abs_rel += x.abs_rel / n;
            m.sq_rel += x.sq_rel / n;
            m.rmse += x.rmse / n;
            m.rmse_log += x.rmse_log / n;
            m.a1 += x.a1 / n;
            m.a2 += x.a2 / n;
            m.a3 += x.a3 / n;
        }
        Some(m)
    }

    /// (name, value) pairs in the paper's column order.
    pub fn columns(&self) -> [(&'static str, f64); 7] {
        [
            ("AbsRel", self.abs_rel),
            ("SqRel", self.sq_rel),
            ("RMSE", self.rmse),
            ("RMSE-log", self.rmse_log),
            ("d<1.25", self.a1),
            ("d<1.25^2", self.a2),
            ("d<1.25^3", self.a3),
        ]
    }
}

/// How a frame is evaluated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Protocol {
    /// Minimum valid GT depth, metres (exclusive).
    pub min_depth: f64,
    /// Maximum valid GT depth, metres (exclusive).
    pub max_depth: f64,
    /// Apply the Garg/Eigen crop.
    pub garg_crop: bool,
    /// Scale predictions by median(g)/median(d) per frame (SfM).
    pub median_scaling: bool,
    /// Clamp predictions to [min_depth, max_depth] after scaling.
    pub clamp: bool,
}

/// Whether pixel (row `v`, column `u`) of an H×W image is inside the Garg/Eigen crop:
/// rows [0.40810811·H, 0.99189189·H), columns [0.03594771·W, 0.96405229·W).
pub fn in_garg_crop(v: u32, u: u32, h: u32, w: u32) -> bool {
    let (r0, r1) = ((0.40810811 * h as f64) as u32, (0.99189189 * h as f64) as u32);
    let (c0, c1) = ((0.03594771 * w as f64) as u32, (0.96405229 * w as f64) as u32);
    v >= r0 && v < r1 && u >= c0 && u < c1
}

pub use crate::stats::median;

/// Metrics of one frame: `pred` and `gt` in metres at the same resolution. Returns `None` when
/// no pixel is valid. Also returns the median-scaling ratio used (1 without scaling).
pub fn frame_metrics(pred: &DepthMap, gt: &DepthMap, p: &Protocol) -> Option<(Metrics, f64)> {
    let (d, g, ratio) = frame_pairs(pred, gt, p)?;
    Metrics::compute(&d, &g).map(|m| (m, ratio))
}

/// The pixels one frame is scored on, as the protocol selects them: (prediction, ground truth,
/// median-scaling ratio), both depths in metres, the prediction scaled (and clamped when
/// `p.clamp`). Pixels count where the ground truth is finite and in (min_depth, max_depth),
/// inside the Garg crop when the protocol asks for it, and the prediction finite and > 0.
/// `None` when the maps differ in size or no pixel is valid.
pub fn frame_pairs(pred: &DepthMap, gt: &DepthMap, p: &Protocol) -> Option<(Vec<f64>, Vec<f64>, f64)> {
    if pred.width != gt.width || pred.height != gt.height {
        return None;
    }
    let mut d = Vec::new();
    let mut g = Vec::new();
    for v in 0..gt.height {
        for u in 0..gt.width {
            let gv = gt.get(u, v) as f64;
            let pv = pred.get(u, v) as f64;
            if !(gv.is_finite() && gv > p.min_depth && gv < p.max_depth) {
                continue;
            }
            if p.garg_crop && !in_garg_crop(v, u, gt.height, gt.width) {
                continue;
            }
            if !pv.is_finite() || pv <= 0.0 {
                continue;
            }
            d.push(pv);
            g.push(gv);
        }
    }
    if d.is_empty() {
        return None;
    }
    let ratio = if p.median_scaling { median(&mut g.clone()) / median(&mut d.clone()) } else { 1.0 };
    for x in d.iter_mut() {
        *x *= ratio;
        if p.clamp {
            *x = x.clamp(p.min_depth, p.max_depth);
        }
    }
    Some((d, g, ratio))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_a_hand_computed_example() {
        // pred 2, gt 1: abs_rel 1, sq_rel 1, rmse 1, log err ln 2, ratio 2 → not within any δ
        // except 1.25³ (1.953 < 2? no). pred 1, gt 1: all perfect.
        let m = Metrics::compute(&[2.0, 1.0], &[1.0, 1.0]).unwrap();
        assert!((m.abs_rel - 0.5).abs() < 1e-12);
        assert!((m.sq_rel - 0.5).abs() < 1e-12);
        assert!((m.rmse - (0.5f64).sqrt()).abs() < 1e-12);
        assert!((m.rmse_log - (0.5 * 2f64.ln().powi(2)).sqrt()).abs() < 1e-12);
        assert_eq!((m.a1, m.a2, m.a3), (0.5, 0.5, 0.5));
        // 1.5 vs 1: ratio 1.5 — fails δ1 (1.25), passes δ2 (1.5625) and δ3.
        let m = Metrics::compute(&[1.5], &[1.0]).unwrap();
        assert_eq!((m.a1, m.a2, m.a3), (0.0, 1.0, 1.0));
        assert!((m.sq_rel - 0.25).abs() < 1e-12);
    }

    #[test]
    fn median_scaling_removes_a_global_scale() {
        let gt = DepthMap { width: 3, height: 1, data: vec![1.0, 2.0, 4.0] };
        let pred = DepthMap { width: 3, height: 1, data: vec![0.5, 1.0, 2.0] };
        let p = Protocol { min_depth: 1e-3, max_depth: 80.0, garg_crop: false, median_scaling: true, clamp: true };
        let (m, ratio) = frame_metrics(&pred, &gt, &p).unwrap();
        assert!((ratio - 2.0).abs() < 1e-12);
        assert!(m.abs_rel.abs() < 1e-12 && m.a1 == 1.0);
        // Median of an even count is the mean of the middle two.
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
    }

    #[test]
    fn caps_and_clamping() {
        let gt = DepthMap { width: 4, height: 1, data: vec![0.0, 90.0, 10.0, f32::NAN] };
        let pred = DepthMap { width: 4, height: 1, data: vec![5.0, 5.0, 200.0, 5.0] };
        let p = Protocol { min_depth: 1e-3, max_depth: 80.0, garg_crop: false, median_scaling: false, clamp: true };
        // Only the 10 m pixel counts; its prediction 200 is clamped to 80: abs_rel = 7.
        let (m, _) = frame_metrics(&pred, &gt, &p).unwrap();
        assert!((m.abs_rel - 7.0).abs() < 1e-9, "{}", m.abs_rel);
        let p2 = Protocol { clamp: false, ..p };
        assert!((frame_metrics(&pred, &gt, &p2).unwrap().0.abs_rel - 19.0).abs() < 1e-9);
    }

    #[test]
    fn garg_crop_bounds_for_kitti_resolution() {
        // At 375×1242: rows [153, 371), cols [44, 1197) (monodepth2's integer crop).
        let (h, w) = (375, 1242);
        assert!(!in_garg_crop(152, 600, h, w) && in_garg_crop(153, 600, h, w));
        assert!(in_garg_crop(370, 600, h, w) && !in_garg_crop(371, 600, h, w));
        assert!(!in_garg_crop(200, 43, h, w) && in_garg_crop(200, 44, h, w));
        assert!(in_garg_crop(200, 1196, h, w) && !in_garg_crop(200, 1197, h, w));
    }
}
