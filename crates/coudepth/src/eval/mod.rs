//! Evaluation: metrics, the protocol (caps, crop, clamp, scaling), and per-domain results.

pub mod boundaries;
pub mod metrics;
pub mod realframes;
pub mod stereo_benchmark;
pub mod suite;

pub use metrics::{Metrics, Protocol};

use crate::config::Config;
use crate::data::sample::{DepthMap, Sample};
use crate::error::Result;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Results of evaluating one predictor on one test set.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct EvalResult {
    /// Mean over all frames.
    pub mean: Metrics,
    /// Mean per domain.
    pub per_domain: BTreeMap<String, Metrics>,
    /// Frames evaluated.
    pub frames: usize,
    /// Frames of the set left out: no ground truth (e.g. a missing velodyne scan), or no valid
    /// ground-truth pixel inside the protocol's range and crop (e.g. an empty scan).
    #[serde(default)]
    pub dropped: usize,
    /// How much the depth varies within a frame, prediction against truth (0 / 0 in results
    /// written before it was measured).
    #[serde(default)]
    pub spread: Spread,
}

/// The within-frame spread of depth, [`crate::stats::log_std`] of each frame's scored pixels,
/// averaged over the frames: what tells a network that predicts one depth for every pixel (a
/// collapsed one, whose metrics are those of a constant depth) from one that predicts a scene.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Mean per-frame std of ln(predicted depth), after the protocol's scaling and clamping.
    pub pred: f64,
    /// Mean per-frame std of ln(ground-truth depth) on the same pixels.
    pub gt: f64,
}

/// A prediction whose within-frame spread is under this fraction of the truth's counts as
/// collapsed to a constant depth ([`EvalResult::collapsed`]). The SfM network that collapsed
/// indoors (README, "Three initialisations of each pose setting") has 0.000 against the
/// truth's 0.318, the working ones 0.16–0.19; a network that only flattens the scene (0.099
/// against 0.318, README "What flattens SfM depth") is not flagged.
pub const COLLAPSED_SPREAD: f64 = 0.1;

impl std::fmt::Display for Spread {
    /// "within-frame std of ln depth 0.000 against the truth's 0.318".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "within-frame std of ln depth {:.3} against the truth's {:.3}", self.pred, self.gt)
    }
}

impl EvalResult {
    /// Whether the predictor gave (nearly) one depth for every pixel of a frame: its mean
    /// within-frame spread under [`COLLAPSED_SPREAD`] × the truth's. False when the truth's
    /// spread is unknown (0).
    pub fn collapsed(&self) -> bool {
        self.spread.gt > 0.0 && self.spread.pred < COLLAPSED_SPREAD * self.spread.gt
    }
}

/// The protocol for a test group under `cfg` (outdoor caps 80 m with the Garg crop, indoor
/// 10 m without it).
pub fn protocol_for(cfg: &Config, indoor: bool, median_scaling: bool) -> Protocol {
    Protocol {
        min_depth: cfg.eval.min_depth,
        max_depth: if indoor { cfg.eval.max_depth_indoor } else { cfg.eval.max_depth_outdoor },
        garg_crop: !indoor && cfg.eval.crop == crate::config::Crop::Garg,
        median_scaling,
        clamp: cfg.eval.clamp,
    }
}

/// Evaluates `predict` (sample → depth in metres at the GT's resolution) on `samples` against
/// [`Sample::gt`] (`stereo_left` picks the stereo camera).
pub fn evaluate(
    samples: &[Sample],
    protocol: &Protocol,
    stereo_left: bool,
    predict: &mut dyn FnMut(&Sample) -> Result<DepthMap>,
) -> Result<EvalResult> {
    let mut all = Vec::new();
    let mut by_domain: BTreeMap<String, Vec<Metrics>> = BTreeMap::new();
    let mut dropped = 0;
    let mut spread_sum = Spread::default();
    for s in samples {
        let Some(gt) = s.gt(stereo_left) else {
            tracing::debug!("{}: no ground truth, left out of the evaluation", s.id());
            dropped += 1;
            continue;
        };
        let pred = predict(s)?;
        if let Some(m) = metrics::frame_pairs(&pred, gt, protocol).and_then(|(d, g, _)| {
            let m = Metrics::compute(&d, &g)?;
            spread_sum.pred += crate::stats::log_std(&d);
            spread_sum.gt += crate::stats::log_std(&g);
            Some(m)
        }) {
            all.push(m);
            by_domain.entry(s.domain().to_string()).or_default().push(m);
        } else {
            tracing::debug!("{}: no valid ground-truth pixel, left out of the evaluation", s.id());
            dropped += 1;
        }
    }
    Ok(EvalResult {
        mean: Metrics::mean(&all).unwrap_or_default(),
        per_domain: by_domain.into_iter().filter_map(|(k, v)| Metrics::mean(&v).map(|m| (k, m))).collect(),
        frames: all.len(),
        dropped,
        spread: Spread { pred: spread_sum.pred / all.len().max(1) as f64, gt: spread_sum.gt / all.len().max(1) as f64 },
    })
}

/// The median of the valid ground-truth depths of `samples` below `max_depth`: the
/// constant-depth baseline's prediction.
pub fn median_gt_depth(samples: &[Sample], stereo_left: bool, max_depth: f64) -> f64 {
    let mut v: Vec<f64> = Vec::new();
    for s in samples {
        if let Some(g) = s.gt(stereo_left) {
            v.extend(g.data.iter().map(|&d| d as f64).filter(|d| d.is_finite() && *d > 0.0 && *d < max_depth).step_by(7));
        }
    }
    if v.is_empty() { 10.0 } else { metrics::median(&mut v) }
}

/// Eigen et al. 2014's "mean" baseline: the per-pixel geometric mean of the valid ground-truth
/// depths (metres, in (0, `max_depth`)) of `train`, on the grid of the first map (maps of
/// another size are left out). A pixel with no valid depth in any map gets the geometric mean
/// of all valid pixels. What it scores is what image position alone tells about depth (road
/// below, sky above, the floor in front): a network must do better to have learned more than
/// the layout. `None` when no sample carries ground truth.
pub fn mean_depth_map(train: &[Sample], stereo_left: bool, max_depth: f64) -> Option<DepthMap> {
    let first = train.iter().find_map(|s| s.gt(stereo_left))?;
    let (w, h) = (first.width, first.height);
    let (mut sum, mut n) = (vec![0.0f64; first.data.len()], vec![0u32; first.data.len()]);
    for g in train.iter().filter_map(|s| s.gt(stereo_left)).filter(|g| g.width == w && g.height == h) {
        for (i, &z) in g.data.iter().enumerate() {
            let z = z as f64;
            if z.is_finite() && z > 0.0 && z < max_depth {
                sum[i] += z.ln();
                n[i] += 1;
            }
        }
    }
    let total: u64 = n.iter().map(|&c| c as u64).sum();
    if total == 0 {
        return None;
    }
    let all = sum.iter().sum::<f64>() / total as f64;
    let data = sum.iter().zip(&n).map(|(s, &c)| (if c > 0 { s / c as f64 } else { all }).exp() as f32).collect();
    Some(DepthMap { width: w, height: h, data })
}

/// (domain, predicted, true) intrinsics `[fx, fy, cx, cy]` in pixels, with the image size
/// (W, H), of each video sample that carries intrinsics; `None` for stereo learners.
fn intrinsics_pairs<'a>(
    learner: &crate::train::Learner,
    samples: &'a [Sample],
) -> Result<Option<Vec<(&'a str, [f64; 4], [f64; 4], (f64, f64))>>> {
    let crate::train::Learner::Sfm(l) = learner else { return Ok(None) };
    let mut out = Vec::new();
    for s in samples {
        if let Sample::Video(v) = s
            && let Some(k) = v.k
        {
            out.push((v.domain.as_str(), l.predict_intrinsics(v)?, [k.fx, k.fy, k.cx, k.cy], (v.t.width as f64, v.t.height as f64)));
        }
    }
    Ok(Some(out))
}

/// Mean absolute error (pixels) of the predicted intrinsics (fx, fy, cx, cy) against the
/// samples' true ones, over the video samples that carry intrinsics; `None` for stereo learners.
pub fn intrinsics_error(learner: &crate::train::Learner, samples: &[Sample]) -> Result<Option<[f64; 4]>> {
    let Some(pairs) = intrinsics_pairs(learner, samples)? else { return Ok(None) };
    if pairs.is_empty() {
        return Ok(None);
    }
    let mut sum = [0.0; 4];
    for (_, p, t, _) in &pairs {
        for i in 0..4 {
            sum[i] += (p[i] - t[i]).abs();
        }
    }
    Ok(Some(sum.map(|x| x / pairs.len() as f64)))
}

/// Per domain (one camera each in the synthetic world): the mean predicted and the mean true
/// intrinsics as fractions of the image, `[fx/W, fy/H, (cx + 0.5)/W, (cy + 0.5)/H]` (pixel
/// centres at integers), over the video samples that carry intrinsics; empty for stereo learners.
pub fn intrinsics_by_domain(learner: &crate::train::Learner, samples: &[Sample]) -> Result<Vec<(String, [f64; 4], [f64; 4])>> {
    let mut acc: BTreeMap<&str, ([f64; 4], [f64; 4], f64)> = BTreeMap::new();
    for (domain, p, t, (w, h)) in intrinsics_pairs(learner, samples)?.unwrap_or_default() {
        let norm = |k: [f64; 4]| [k[0] / w, k[1] / h, (k[2] + 0.5) / w, (k[3] + 0.5) / h];
        let (p, t) = (norm(p), norm(t));
        let e = acc.entry(domain).or_insert(([0.0; 4], [0.0; 4], 0.0));
        for i in 0..4 {
            e.0[i] += p[i];
            e.1[i] += t[i];
        }
        e.2 += 1.0;
    }
    Ok(acc.into_iter().map(|(d, (p, t, n))| (d.to_string(), p.map(|x| x / n), t.map(|x| x / n))).collect())
}

/// `pred` scaled by median(gt)/median(pred) over valid pixels (to show SfM depth in metres).
pub fn median_scaled(pred: &DepthMap, gt: &DepthMap) -> DepthMap {
    let mut g: Vec<f64> = gt.data.iter().filter(|&&x| DepthMap::valid(x)).map(|&x| x as f64).collect();
    let mut d: Vec<f64> = pred.data.iter().zip(&gt.data).filter(|(_, g)| DepthMap::valid(**g)).map(|(&x, _)| x as f64).collect();
    if g.is_empty() || d.is_empty() {
        return pred.clone();
    }
    let r = (metrics::median(&mut g) / metrics::median(&mut d)) as f32;
    DepthMap { width: pred.width, height: pred.height, data: pred.data.iter().map(|x| x * r).collect() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synthetic::{Domain, Rig, Sequence};
    use crate::train::Learner;

    /// A video sample whose only content is its ground-truth depth (2×1 pixels).
    fn with_depth(d: [f32; 2]) -> Sample {
        let mut v = Sequence::new(Domain::parse("city").unwrap(), 1, 4).video(0, 2, 1);
        v.depth_t = Some(DepthMap { width: 2, height: 1, data: d.to_vec() });
        Sample::Video(v)
    }

    #[test]
    fn mean_depth_map_is_the_per_pixel_geometric_mean_of_valid_depths() {
        // Pixel 0: 1 m and 4 m → √(1·4) = 2 m. Pixel 1: sky (0) in one map and beyond
        // max_depth (90 m) in the other, so no valid depth: it gets the geometric mean of all
        // valid pixels, again √(1·4) = 2 m. A third map valid only at pixel 1 (8 m) makes
        // pixel 1 8 m and leaves pixel 0 at 2 m.
        let two = [with_depth([1.0, 0.0]), with_depth([4.0, 90.0])];
        let m = mean_depth_map(&two, false, 80.0).unwrap();
        assert!((m.data[0] - 2.0).abs() < 1e-5 && (m.data[1] - 2.0).abs() < 1e-5, "{:?}", m.data);
        let three = [with_depth([1.0, 0.0]), with_depth([4.0, 90.0]), with_depth([0.0, 8.0])];
        let m = mean_depth_map(&three, false, 80.0).unwrap();
        assert!((m.data[0] - 2.0).abs() < 1e-5 && (m.data[1] - 8.0).abs() < 1e-4, "{:?}", m.data);
        // No valid depth anywhere: no baseline.
        assert!(mean_depth_map(&[with_depth([0.0, 0.0])], false, 80.0).is_none());
    }

    #[test]
    fn a_constant_prediction_is_collapsed_and_the_truth_is_not() {
        // Two frames, truths (2 m, 8 m) and (1 m, 1 m): their ln spreads are ln 2 and 0, so
        // the truth's mean spread is ln(2)/2. Median-scaled as SfM is scored.
        let frames = [with_depth([2.0, 8.0]), with_depth([1.0, 1.0])];
        let p = Protocol { min_depth: 1e-3, max_depth: 80.0, garg_crop: false, median_scaling: true, clamp: true };
        let constant = evaluate(&frames, &p, false, &mut |_| Ok(DepthMap { width: 2, height: 1, data: vec![5.0, 5.0] })).unwrap();
        assert!((constant.spread.gt - 2f64.ln() / 2.0).abs() < 1e-6, "{:?}", constant.spread);
        assert!(constant.spread.pred.abs() < 1e-12 && constant.collapsed(), "{:?}", constant.spread);
        // The truth itself (at any scale) spreads as the truth does.
        let truth = evaluate(&frames, &p, false, &mut |s| {
            let g = s.gt(false).cloned().unwrap();
            Ok(DepthMap { data: g.data.iter().map(|d| 3.0 * d).collect(), ..g })
        })
        .unwrap();
        assert!((truth.spread.pred - truth.spread.gt).abs() < 1e-6 && !truth.collapsed(), "{:?}", truth.spread);
        // A prediction at 0.2 × the truth's spread (depth = g^0.2) is flat, not collapsed;
        // at 0.05 × it is collapsed.
        for (power, want) in [(0.2f32, false), (0.05, true)] {
            let r = evaluate(&frames, &p, false, &mut |s| {
                let g = s.gt(false).cloned().unwrap();
                Ok(DepthMap { data: g.data.iter().map(|d| d.powf(power)).collect(), ..g })
            })
            .unwrap();
            assert!((r.spread.pred - power as f64 * r.spread.gt).abs() < 1e-6, "{power}: {:?}", r.spread);
            assert_eq!(r.collapsed(), want, "{power}: {:?}", r.spread);
        }
        // Results written before the spread was measured (0 / 0) are not called collapsed.
        assert!(!EvalResult::default().collapsed());
    }

    #[test]
    fn intrinsics_by_domain_reports_each_camera_against_its_rig() {
        let mut cfg = Config::tiny();
        cfg.mode = crate::config::Mode::Sfm;
        crate::rng::seed_torch(3);
        let learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        let samples: Vec<Sample> = ["city", "office"]
            .iter()
            .flat_map(|d| (0..2).map(move |i| Sample::Video(Sequence::new(Domain::parse(d).unwrap(), 1, 4).video(i, 96, 64))))
            .collect();
        let rows = intrinsics_by_domain(&learner, &samples).unwrap();
        assert_eq!(rows.len(), 2);
        for (name, pred, truth) in &rows {
            // The truth is the rig's table (fractions of the image), whatever the resolution.
            let r = Rig::for_kind(Domain::parse(name).unwrap().kind);
            for (t, want) in truth.iter().zip([r.fx_w, r.fy_h, r.cx_w, r.cy_h]) {
                assert!((t - want).abs() < 1e-9, "{name}: {truth:?}");
            }
            // The prediction is the mean over that domain's two pairs.
            let mine: Vec<&Sample> = samples.iter().filter(|s| s.domain() == name).collect();
            let crate::train::Learner::Sfm(l) = &learner else { unreachable!() };
            let mean_fx: f64 =
                mine.iter().map(|s| if let Sample::Video(v) = s { l.predict_intrinsics(v).unwrap()[0] / 96.0 } else { 0.0 }).sum::<f64>()
                    / 2.0;
            assert!((pred[0] - mean_fx).abs() < 1e-9);
        }
    }
}
