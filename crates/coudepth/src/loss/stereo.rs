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
/// the right view's grid. The single-scale case of [`stereo_loss_multiscale`].
pub fn stereo_loss(left: &Tensor, right: &Tensor, disp: &Tensor, cfg: &LossConfig) -> StereoLoss {
    stereo_loss_multiscale(left, right, std::slice::from_ref(disp), cfg)
}

/// monodepth2's multi-scale form of [`stereo_loss`]: `disps[s]` (at least one) is the disparity
/// (width fraction) of scale s, N×1×(H/2^s)×(W/2^s), on the right view's grid. Each is
/// upsampled bilinearly to H×W for its photometric term (the reconstruction is always at full
/// resolution); its smoothness is taken at its own resolution against the edge image resized
/// to it and weighed by 1/2^s. Each photometric term is the mean over pixels and channels, or
/// with `loss.stereo_occlusion_mask` over the pixels [`visible_in_left`] by that scale's
/// upsampled disparity. The photometric and smoothness terms are the means over the scales;
/// total = photometric + β_s·smoothness.
pub fn stereo_loss_multiscale(left: &Tensor, right: &Tensor, disps: &[Tensor], cfg: &LossConfig) -> StereoLoss {
    let s = right.size();
    let (h, w) = (s[2], s[3]);
    let edges = if cfg.stereo_smooth_edges == crate::config::SmoothEdges::Target { right } else { left };
    let (mut photos, mut smooths) = (Vec::new(), Vec::new());
    for (i, d) in disps.iter().enumerate() {
        let ds = d.size();
        let same = (ds[2], ds[3]) == (h, w);
        let full = if same { d.shallow_clone() } else { d.upsample_bilinear2d([h, w], false, None, None) };
        let recon = reconstruct_right_from_left(left, &full);
        let e = photometric(&recon, right, cfg.l1_weight, cfg.ssim_weight);
        photos.push(if cfg.stereo_occlusion_mask {
            let m = visible_in_left(&full.detach());
            (e * &m).sum(Kind::Float) / (m.sum(Kind::Float) * s[1]).clamp_min(1.0)
        } else {
            e.mean(Kind::Float)
        });
        let e = if same { edges.shallow_clone() } else { edges.upsample_bilinear2d([ds[2], ds[3]], false, None, None) };
        smooths.push(edge_aware_smoothness(d, &e) / f64::powi(2.0, i as i32));
    }
    let photo = Tensor::stack(&photos, 0).mean(Kind::Float);
    let smooth = Tensor::stack(&smooths, 0).mean(Kind::Float);
    let total = &photo + &smooth * cfg.smooth_weight;
    StereoLoss { total, photometric: photo, smoothness: smooth }
}

/// Whether each right-view pixel's match in the left view is seen there: 1 where the pixel
/// u (disparity d(u), width fraction, N×1×H×W) lands at u + d(u)·W inside the left image
/// (≤ W − 1) and no pixel u′ < u of its row lands beyond it by more than
/// [`OCCLUSION_TOLERANCE_PX`] (max_{u′≤u} (u′ + d(u′)·W) − (u + d(u)·W) ≤ tolerance: a nearer
/// pixel to its left would cover it in the left view), 0 elsewhere. N×1×H×W, of `disp`'s kind.
/// A background strip of width d_f − d_b px right of a foreground edge is hidden, as the
/// geometry of a rectified pair says.
pub fn visible_in_left(disp: &Tensor) -> Tensor {
    let w = disp.size()[3];
    let u = Tensor::arange(w, (disp.kind(), disp.device())).view([1, 1, 1, w]);
    let lands = u + disp * w as f64;
    let (reach, _) = lands.cummax(3);
    let seen = (&reach - &lands).le(OCCLUSION_TOLERANCE_PX);
    let inside = lands.le((w - 1) as f64);
    seen.logical_and(&inside).to_kind(disp.kind())
}

/// How far (pixels) a nearer pixel may land beyond a pixel's match before that match counts
/// as hidden ([`visible_in_left`]).
pub const OCCLUSION_TOLERANCE_PX: f64 = 0.5;

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn cfg() -> LossConfig {
        crate::config::Config::tiny().loss
    }

    #[test]
    fn multi_scale_with_one_constant_disparity_at_every_scale_is_the_single_scale_loss() {
        // A right view that is the left one shifted by 3 px, and the disparity 3/W at every
        // scale: upsampling a constant gives the same map, so each scale's photometric term is
        // the single-scale one, and a constant has zero smoothness at every scale.
        tch::manual_seed(3);
        let (h, w) = (32i64, 64i64);
        let left = Tensor::rand([1, 3, h, w], (Kind::Float, Device::Cpu));
        let right = left.roll([-3], [3]);
        let d = |s: i64| Tensor::full([1, 1, h >> s, w >> s], 3.0 / w as f64, (Kind::Float, Device::Cpu));
        let single = stereo_loss(&left, &right, &d(0), &cfg());
        let multi = stereo_loss_multiscale(&left, &right, &[d(0), d(1), d(2), d(3)], &cfg());
        let (a, b) = (single.total.double_value(&[]), multi.total.double_value(&[]));
        assert!((a - b).abs() < 1e-6, "single {a} multi {b}");
        assert_eq!(multi.smoothness.double_value(&[]), 0.0);
    }

    /// `rows` identical rows of 20 px (1×1×rows×20, width fraction): background at 1 px of
    /// disparity, a foreground object at columns 5..=8 at 5 px.
    fn step_disparity(rows: i64) -> Tensor {
        let w = 20i64;
        let d: Vec<f32> = (0..w).map(|u| if (5..=8).contains(&u) { 5.0 } else { 1.0 }).collect();
        (Tensor::from_slice(&d).view([1, 1, 1, w]) / w as f64).expand([1, 1, rows, w], false).contiguous()
    }

    #[test]
    fn a_strip_right_of_a_nearer_object_and_matches_beyond_the_border_are_hidden() {
        // One row of 20 px: background at 1 px disparity, a foreground object at columns 5..=8
        // at 5 px. Background pixel u lands at u + 1; the object's last pixel lands at 8 + 5 =
        // 13, so background pixels with u + 1 < 13 − 0.5, u = 9, 10, 11, are hidden (a strip of
        // d_f − d_b − 1 = 3 px beyond the edge: pixel 12 lands at 13, tied, and is seen). Pixel
        // 19 lands at 20 > W − 1 = 19: outside. Everything else is seen.
        let m = Vec::<f32>::try_from(visible_in_left(&step_disparity(1)).flatten(0, -1)).unwrap();
        let hidden: Vec<usize> = m.iter().enumerate().filter(|(_, v)| **v == 0.0).map(|(i, _)| i).collect();
        assert_eq!(hidden, vec![9, 10, 11, 19]);
    }

    #[test]
    fn the_occlusion_mask_leaves_hidden_pixels_out_of_the_photometric_mean() {
        // The same row; a left image of random values and a right image that matches the left
        // at every seen pixel's disparity but is garbage at the hidden ones: the masked
        // photometric term (L1 only) is 0, the unmasked one is not.
        tch::manual_seed(5);
        // Four identical rows (the SSIM window needs more than one, even at weight 0).
        let disp = step_disparity(4);
        let left = Tensor::rand([1, 3, 4, 20], (Kind::Float, Device::Cpu));
        let recon = reconstruct_right_from_left(&left, &disp);
        let m = visible_in_left(&disp);
        let right = &recon * &m + (1.0 - &m) * 7.0;
        let mut c = cfg();
        c.l1_weight = 1.0;
        c.ssim_weight = 0.0;
        c.smooth_weight = 0.0;
        let plain = stereo_loss(&left, &right, &disp, &c).photometric.double_value(&[]);
        c.stereo_occlusion_mask = true;
        let masked = stereo_loss(&left, &right, &disp, &c).photometric.double_value(&[]);
        assert!(masked.abs() < 1e-6, "masked {masked}");
        assert!(plain > 0.5, "unmasked {plain}");
    }

    #[test]
    fn a_coarse_scale_s_smoothness_counts_at_one_over_two_to_the_s() {
        // Constant images (edge weights exp(0) = 1). Scale 1 (16×32) carries the ramp
        // d = a + b·u, the others are constant: d/mean(d) has ∂x = b/mean(d) everywhere
        // (mean(d) = a + b·(w−1)/2) and ∂y = 0, so the scale's smoothness is b/mean(d), weighed
        // 1/2 and averaged over 4 scales.
        let (h, w) = (32i64, 64i64);
        let img = Tensor::full([1, 3, h, w], 0.5, (Kind::Float, Device::Cpu));
        let c = |s: i64| Tensor::full([1, 1, h >> s, w >> s], 0.05, (Kind::Float, Device::Cpu));
        let (a, b, w1) = (0.02, 0.001, 32.0);
        let ramp = (Tensor::arange(32, (Kind::Float, Device::Cpu)) * b + a).view([1, 1, 1, 32]).expand([1, 1, 16, 32], false).contiguous();
        let l = stereo_loss_multiscale(&img, &img, &[c(0), ramp, c(2), c(3)], &cfg());
        let want = b / (a + b * (w1 - 1.0) / 2.0) / 2.0 / 4.0;
        let got = l.smoothness.double_value(&[]);
        assert!((got - want).abs() < 1e-5 * want.max(1e-3), "smoothness {got}, closed form {want}");
    }
}
