//! The stereo objective (METHOD.md §2.2): reconstruct the right image from the left with the
//! predicted disparity, photometric term over the whole image plus edge-aware smoothness.

use super::{edge_aware_smoothness, photometric};
use crate::config::LossConfig;
use crate::geometry::warp::reconstruct_right_from_left;
use tch::{Kind, Tensor};

/// The terms of one stereo loss evaluation (scalars, still attached to the graph).
pub struct StereoLoss {
    /// photometric + β_s · smoothness.
    pub total: Tensor,
    /// Mean photometric term.
    pub photometric: Tensor,
    /// Smoothness.
    pub smoothness: Tensor,
}

/// `left`, `right`: N×3×H×W normalised images; `disp`: N×1×H×W disparity (width fraction) on
/// the right view's grid.
pub fn stereo_loss(left: &Tensor, right: &Tensor, disp: &Tensor, cfg: &LossConfig) -> StereoLoss {
    let recon = reconstruct_right_from_left(left, disp);
    let photo = photometric(&recon, right, cfg.l1_weight, cfg.ssim_weight).mean(Kind::Float);
    let edges = if cfg.stereo_smooth_edges == crate::config::SmoothEdges::Target { right } else { left };
    let smooth = edge_aware_smoothness(disp, edges);
    let total = &photo + &smooth * cfg.smooth_weight;
    StereoLoss { total, photometric: photo, smoothness: smooth }
}
