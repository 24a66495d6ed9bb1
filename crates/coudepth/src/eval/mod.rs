//! Evaluation: metrics, the protocol (caps, crop, clamp, scaling), and per-domain results.

pub mod metrics;
pub mod middlebury;
pub mod suite;

pub use metrics::{Metrics, Protocol};

use crate::config::Config;
use crate::data::sample::{DepthMap, StereoSample};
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
}

/// The protocol for a test group under `cfg` (outdoor caps 80 m with the Garg crop, indoor
/// 10 m without it).
pub fn protocol_for(cfg: &Config, indoor: bool, median_scaling: bool) -> Protocol {
    Protocol {
        min_depth: cfg.eval.min_depth,
        max_depth: if indoor {
            cfg.eval.max_depth_indoor
        } else {
            cfg.eval.max_depth_outdoor
        },
        garg_crop: !indoor && cfg.eval.crop == "garg",
        median_scaling,
        clamp: cfg.eval.clamp,
    }
}

/// Evaluates `predict` (sample → depth in metres of the camera chosen by `left_gt`) on `samples`.
pub fn evaluate_stereo(
    samples: &[StereoSample],
    protocol: &Protocol,
    left_gt: bool,
    predict: &mut dyn FnMut(&StereoSample) -> Result<DepthMap>,
) -> Result<EvalResult> {
    let mut all = Vec::new();
    let mut by_domain: BTreeMap<String, Vec<Metrics>> = BTreeMap::new();
    for s in samples {
        let gt = if left_gt {
            &s.depth_left
        } else {
            &s.depth_right
        };
        let Some(gt) = gt else { continue };
        let pred = predict(s)?;
        if let Some((m, _)) = metrics::frame_metrics(&pred, gt, protocol) {
            all.push(m);
            by_domain.entry(s.domain.clone()).or_default().push(m);
        }
    }
    Ok(EvalResult {
        mean: Metrics::mean(&all).unwrap_or_default(),
        per_domain: by_domain
            .into_iter()
            .filter_map(|(k, v)| Metrics::mean(&v).map(|m| (k, m)))
            .collect(),
        frames: all.len(),
    })
}

/// The median of the valid ground-truth depths of `samples` (right camera unless `left_gt`):
/// the constant-depth baseline's prediction.
pub fn median_gt_depth(samples: &[StereoSample], left_gt: bool, max_depth: f64) -> f64 {
    let mut v: Vec<f64> = Vec::new();
    for s in samples {
        let gt = if left_gt {
            &s.depth_left
        } else {
            &s.depth_right
        };
        if let Some(g) = gt {
            v.extend(
                g.data
                    .iter()
                    .map(|&d| d as f64)
                    .filter(|d| d.is_finite() && *d > 0.0 && *d < max_depth)
                    .step_by(7),
            );
        }
    }
    if v.is_empty() {
        10.0
    } else {
        metrics::median(&mut v)
    }
}
