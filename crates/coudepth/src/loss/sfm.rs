//! The structure-from-motion objective (METHOD.md §2.3, SC-SfMLearner style): inverse warping
//! both ways, auto-mask, geometry consistency with the self-discovered weight, smoothness.

use super::{edge_aware_smoothness, ssim_term};
use crate::config::LossConfig;
use crate::geometry::warp::{inside_image, project_to_reference, sample_at_pixels};
use tch::{Kind, Tensor};

/// The terms of one direction.
pub struct Direction {
    /// Σ(w·photometric·mask)/Σ mask.
    pub photo: Tensor,
    /// Σ(depth_diff·mask)/Σ mask.
    pub geom: Tensor,
    /// Fraction of pixels kept by the mask (for logging).
    pub mask_fraction: f64,
}

/// One direction: reconstruct `target` (N×3×H×W normalised) from `reference` with the target's
/// depth `depth_tgt` and the reference's `depth_ref` (N×1×H×W), intrinsics `k` (N×3×3 or 3×3,
/// pixels) and `ref_from_target` (N×3×4). `min_mask` = the least number of masked values (over
/// 3 channels) below which both terms are 0. `geometry_scale` ∈ [0, 1] multiplies depth_diff in
/// both the geometry term and the self-discovered weight (1 = METHOD.md; the pre-training
/// warm-up ramps it, `loss.sfm_geometry_warmup`).
#[allow(clippy::too_many_arguments)]
pub fn direction(
    target: &Tensor,
    reference: &Tensor,
    depth_tgt: &Tensor,
    depth_ref: &Tensor,
    k: &Tensor,
    ref_from_target: &Tensor,
    cfg: &LossConfig,
    min_mask: f64,
    geometry_scale: f64,
) -> Direction {
    let s = target.size();
    let (h, w) = (s[2], s[3]);
    let (pix, z) = project_to_reference(depth_tgt, k, ref_from_target);
    let recon = sample_at_pixels(reference, &pix);
    let sampled_depth = sample_at_pixels(depth_ref, &pix);
    let valid = inside_image(&pix, w, h, 0.5);
    let diff = (target - &recon).abs().clamp(0.0, 1.0);
    // Auto-mask (no gradient): keep pixels the warp explains better than no motion at all.
    let auto = if cfg.sfm_auto_mask {
        let identity = (target - reference).abs().mean_dim(1, true, Kind::Float);
        diff.mean_dim(1, true, Kind::Float).lt_tensor(&identity).logical_and(&valid)
    } else {
        valid
    };
    let auto = auto.to_kind(Kind::Float).detach();
    let depth_diff = if cfg.sfm_geometry {
        ((&sampled_depth - &z).abs() / (&sampled_depth + &z)).clamp(0.0, 1.0) * geometry_scale
    } else {
        z.zeros_like()
    };
    let weight = 1.0 - &depth_diff;
    let photo_map = (&diff * cfg.l1_weight + ssim_term(target, &recon) * cfg.ssim_weight) * &weight;
    let mask3 = auto.expand_as(&photo_map);
    let count = mask3.sum(Kind::Float).double_value(&[]);
    let mask_fraction = auto.mean(Kind::Float).double_value(&[]);
    if count <= min_mask {
        let zero = (photo_map.sum(Kind::Float) * 0.0).shallow_clone();
        return Direction { photo: zero.shallow_clone(), geom: zero, mask_fraction };
    }
    let photo = (&photo_map * &mask3).sum(Kind::Float) / count;
    let geom = (&depth_diff * &auto).sum(Kind::Float) / auto.sum(Kind::Float).clamp_min(1.0);
    Direction { photo, geom, mask_fraction }
}

/// All terms of the SfM loss.
pub struct SfmLoss {
    /// (photo_f + photo_r) + 0.5·(geom_f + geom_r) + β_s·(smooth_t + smooth_t1).
    pub total: Tensor,
    /// photo_f + photo_r.
    pub photo: Tensor,
    /// geom_f + geom_r.
    pub geom: Tensor,
    /// smooth_t + smooth_t1.
    pub smooth: Tensor,
    /// Mean mask fraction of the two directions.
    pub mask_fraction: f64,
}

/// Both directions summed. `t`, `t1`: N×3×H×W normalised frames; `disp_t`, `disp_t1`: N×1×H×W
/// SfM disparities (depth = 1/disp); `k`: N×3×3 intrinsics; `t1_from_t` and `t_from_t1`:
/// N×3×4 poses; `smooth_weight` = β_s; `smooth_on_depth` = the authors' variant;
/// `geometry_scale` as in [`direction`] (1 = METHOD.md). The single-scale case of
/// [`sfm_loss_multiscale`].
#[allow(clippy::too_many_arguments)]
pub fn sfm_loss(
    t: &Tensor,
    t1: &Tensor,
    disp_t: &Tensor,
    disp_t1: &Tensor,
    k: &Tensor,
    t1_from_t: &Tensor,
    t_from_t1: &Tensor,
    cfg: &LossConfig,
    smooth_weight: f64,
    smooth_on_depth: bool,
    geometry_scale: f64,
) -> SfmLoss {
    sfm_loss_multiscale(
        t,
        t1,
        std::slice::from_ref(disp_t),
        std::slice::from_ref(disp_t1),
        k,
        t1_from_t,
        t_from_t1,
        cfg,
        smooth_weight,
        smooth_on_depth,
        geometry_scale,
    )
}

/// monodepth2's multi-scale form of [`sfm_loss`] (`loss.multi_scale`): `disps_t[s]` and
/// `disps_t1[s]` (the same number, at least one) are the SfM disparities of scale s,
/// N×1×(H/2^s)×(W/2^s). Each is upsampled bilinearly to H×W, where both directions' warps,
/// auto-masks, photometric and geometry terms are taken with its depth 1/disp (the frames and
/// `k`, pixels of H×W, are never resized); its smoothness is taken at its own resolution
/// against the frame resized to it and weighed by 1/2^s. The photometric, geometry and
/// smoothness terms and the mask fraction are the means over the scales; total =
/// photo + 0.5·geom + β_s·smooth as at one scale.
#[allow(clippy::too_many_arguments)]
pub fn sfm_loss_multiscale(
    t: &Tensor,
    t1: &Tensor,
    disps_t: &[Tensor],
    disps_t1: &[Tensor],
    k: &Tensor,
    t1_from_t: &Tensor,
    t_from_t1: &Tensor,
    cfg: &LossConfig,
    smooth_weight: f64,
    smooth_on_depth: bool,
    geometry_scale: f64,
) -> SfmLoss {
    let s = t.size();
    let (h, w) = (s[2], s[3]);
    // 1e4 of the 3-channel count at 256×320, scaled with the image area.
    let min_mask = 1e4 * (h * w) as f64 / (256.0 * 320.0);
    let (mut photos, mut geoms, mut smooths, mut fraction) = (Vec::new(), Vec::new(), Vec::new(), 0.0);
    for (i, (disp_t, disp_t1)) in disps_t.iter().zip(disps_t1).enumerate() {
        let ds = disp_t.size();
        let same = (ds[2], ds[3]) == (h, w);
        let full = |d: &Tensor| if same { d.shallow_clone() } else { d.upsample_bilinear2d([h, w], false, None, None) };
        let (d_t, d_t1) = (full(disp_t).reciprocal(), full(disp_t1).reciprocal());
        let f = direction(t, t1, &d_t, &d_t1, k, t1_from_t, cfg, min_mask, geometry_scale);
        let r = direction(t1, t, &d_t1, &d_t, k, t_from_t1, cfg, min_mask, geometry_scale);
        let at_scale = |img: &Tensor| if same { img.shallow_clone() } else { img.upsample_bilinear2d([ds[2], ds[3]], false, None, None) };
        let smooth = if smooth_on_depth {
            let (s_t, s_t1) = (disp_t.reciprocal(), disp_t1.reciprocal());
            edge_aware_smoothness(&s_t, &s_t) + edge_aware_smoothness(&s_t1, &s_t1)
        } else {
            edge_aware_smoothness(disp_t, &at_scale(t)) + edge_aware_smoothness(disp_t1, &at_scale(t1))
        };
        photos.push(&f.photo + &r.photo);
        geoms.push(&f.geom + &r.geom);
        smooths.push(smooth / f64::powi(2.0, i as i32));
        fraction += 0.5 * (f.mask_fraction + r.mask_fraction);
    }
    // One scale is returned as it is (METHOD.md's loss, bit for bit); several are averaged in
    // their own kind.
    let mean = |v: &[Tensor]| if v.len() == 1 { v[0].shallow_clone() } else { Tensor::stack(v, 0).mean(None::<Kind>) };
    let (photo, geom, smooth) = (mean(&photos), mean(&geoms), mean(&smooths));
    let total = &photo + &geom * 0.5 + &smooth * smooth_weight;
    SfmLoss { total, photo, geom, smooth, mask_fraction: fraction / photos.len().max(1) as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::geometry::warp::{k_tensor, pose_tensor};
    use crate::geometry::{Intrinsics, Pose};
    use tch::Device;

    const F: (Kind, Device) = (Kind::Double, Device::Cpu);

    fn setup() -> (Tensor, Tensor, Tensor, Tensor) {
        tch::manual_seed(5);
        let (h, w) = (12, 16);
        // A smooth textured image; depth = a tilted plane.
        let u = Tensor::arange(w, F).view([1, 1, 1, w]);
        let v = Tensor::arange(h, F).view([1, 1, h, 1]);
        let img = ((&u * 0.6).sin() * (&v * 0.4).cos()).expand([1, 3, h, w], false).contiguous();
        let depth = (v * 0.05 + 3.0).expand([1, 1, h, w], false).contiguous();
        let k =
            k_tensor(&Intrinsics { fx: 20.0, fy: 20.0, cx: 7.5, cy: 5.5, width: w as u32, height: h as u32 }, Kind::Double).unsqueeze(0);
        (img, depth, k, Tensor::zeros([1], F))
    }

    #[test]
    fn identity_pose_and_any_depth_reproduce_the_image() {
        let (img, depth, k, _) = setup();
        let cfg = Config::tiny().loss;
        let id = pose_tensor(&Pose::identity(), Kind::Double);
        let d = direction(&img, &img, &depth, &depth, &k, &id, &cfg, 0.0, 1.0);
        // Nothing moves: the reconstruction is exact, depth_diff 0. The auto-mask drops every
        // pixel (no better than no motion), so both terms are 0.
        assert!(d.photo.double_value(&[]).abs() < 1e-12);
        assert!(d.geom.double_value(&[]).abs() < 1e-12);
        let (pix, z) = project_to_reference(&depth, &k, &id);
        assert!((sample_at_pixels(&img, &pix) - &img).abs().max().double_value(&[]) < 1e-9);
        assert!((z - &depth).abs().max().double_value(&[]) < 1e-12);
    }

    #[test]
    fn warp_gradient_wrt_depth_and_pose_matches_finite_differences() {
        let (img, depth, k, _) = setup();
        let reference = (&img * 0.9 + 0.05).roll([1], [3]);
        let wts = Tensor::randn([1, 3, 12, 16], F);
        let pose0 = Tensor::from_slice(&[0.05f64, -0.02, 0.1, 0.01, 0.02, -0.015]).view([1, 6]);
        let f = |d: &Tensor, p6: &Tensor| {
            let m = crate::model::pose::pose_matrix(p6);
            let (pix, _) = project_to_reference(d, &k, &m);
            (sample_at_pixels(&reference, &pix) * &wts).sum(Kind::Double)
        };
        let d = depth.copy().set_requires_grad(true);
        let p = pose0.copy().set_requires_grad(true);
        f(&d, &p).backward();
        let (gd, gp) = (d.grad(), p.grad());
        let eps = 1e-6;
        for i in 0..6 {
            let mut a = pose0.copy();
            let mut b = pose0.copy();
            let x = pose0.double_value(&[0, i]);
            let _ = a.get(0).get(i).fill_(x + eps);
            let _ = b.get(0).get(i).fill_(x - eps);
            let fd = (f(&depth, &a).double_value(&[]) - f(&depth, &b).double_value(&[])) / (2.0 * eps);
            let an = gp.double_value(&[0, i]);
            assert!((fd - an).abs() < 1e-4 * (1.0 + fd.abs()), "pose[{i}]: fd {fd} vs {an}");
            let _ = (&mut a, &mut b);
        }
        for (vv, uu) in [(3, 4), (6, 8), (9, 10)] {
            let mut a = depth.copy();
            let mut b = depth.copy();
            let x = depth.double_value(&[0, 0, vv, uu]);
            let _ = a.get(0).get(0).get(vv).get(uu).fill_(x + eps);
            let _ = b.get(0).get(0).get(vv).get(uu).fill_(x - eps);
            let fd = (f(&a, &pose0).double_value(&[]) - f(&b, &pose0).double_value(&[])) / (2.0 * eps);
            let an = gd.double_value(&[0, 0, vv, uu]);
            assert!((fd - an).abs() < 1e-4 * (1.0 + fd.abs()), "depth({vv},{uu}): fd {fd} vs {an}");
            let _ = (&mut a, &mut b);
        }
    }

    #[test]
    fn the_auto_mask_and_geometry_switches_do_what_they_say() {
        let (img, depth, k, _) = setup();
        let mut cfg = Config::tiny().loss;
        let id = pose_tensor(&Pose::identity(), Kind::Double);
        // No motion: the auto-mask drops every pixel; without it every pixel projects inside.
        assert_eq!(direction(&img, &img, &depth, &depth, &k, &id, &cfg, 0.0, 1.0).mask_fraction, 0.0);
        cfg.sfm_auto_mask = false;
        assert_eq!(direction(&img, &img, &depth, &depth, &k, &id, &cfg, 0.0, 1.0).mask_fraction, 1.0);
        // A reference depth three times too far: depth_diff ≈ 0.5 everywhere, so the geometry
        // term is large and the self-discovered weight halves the photometric term. Switched
        // off, the geometry term is exactly 0 and the photometric term is unweighted (larger).
        let p = pose_tensor(&Pose::translation([0.05, 0.0, 0.0]), Kind::Double);
        let reference = img.roll([1], [3]);
        let far = &depth * 3.0;
        let on = direction(&img, &reference, &depth, &far, &k, &p, &cfg, 0.0, 1.0);
        assert!(on.geom.double_value(&[]) > 0.4);
        // The warm-up's scale s multiplies depth_diff: the geometry term is s times the full one,
        // the weight 1 − s·depth_diff; at s = 0 both are as if switched off.
        let quarter = direction(&img, &reference, &depth, &far, &k, &p, &cfg, 0.0, 0.25);
        let g = quarter.geom.double_value(&[]) / on.geom.double_value(&[]);
        assert!((g - 0.25).abs() < 1e-9, "geometry term at scale 0.25: {g} of the full one");
        let none = direction(&img, &reference, &depth, &far, &k, &p, &cfg, 0.0, 0.0);
        cfg.sfm_geometry = false;
        let off = direction(&img, &reference, &depth, &far, &k, &p, &cfg, 0.0, 1.0);
        assert_eq!(off.geom.double_value(&[]), 0.0);
        assert_eq!(none.geom.double_value(&[]), 0.0);
        assert!((none.photo.double_value(&[]) - off.photo.double_value(&[])).abs() < 1e-12);
        let ratio = on.photo.double_value(&[]) / off.photo.double_value(&[]);
        assert!((0.4..0.6).contains(&ratio), "weighted / unweighted photometric term {ratio}");
    }

    #[test]
    fn the_multi_scale_loss_is_the_mean_of_each_scales_full_resolution_loss() {
        // Scale s carries a constant disparity c_s at (H/2^s)×(W/2^s). Upsampling a constant
        // gives the same constant at H×W, so each scale's photometric and geometry terms are
        // those of the single-scale loss at disparity c_s, and a constant has zero smoothness.
        // (The terms are summed in fp32: compared to 1e-6.)
        let (img, _, k, _) = setup();
        let cfg = Config::tiny().loss;
        let p = pose_tensor(&Pose::translation([0.08, 0.0, 0.02]), Kind::Double);
        let back = pose_tensor(&Pose::translation([-0.08, 0.0, -0.02]), Kind::Double);
        let reference = (&img * 0.9 + 0.05).roll([1], [3]);
        let (h, w) = (12i64, 16i64);
        let c = [0.25, 0.4, 0.7];
        let at = |s: usize, v: f64| Tensor::full([1, 1, h >> s, w >> s], v, F);
        let single: Vec<SfmLoss> =
            c.iter().map(|&v| sfm_loss(&img, &reference, &at(0, v), &at(0, v), &k, &p, &back, &cfg, 0.1, false, 1.0)).collect();
        let disps: Vec<Tensor> = c.iter().enumerate().map(|(s, &v)| at(s, v)).collect();
        let multi = sfm_loss_multiscale(&img, &reference, &disps, &disps, &k, &p, &back, &cfg, 0.1, false, 1.0);
        let mean = |f: &dyn Fn(&SfmLoss) -> f64| single.iter().map(f).sum::<f64>() / 3.0;
        let photo = mean(&|l| l.photo.double_value(&[]));
        let geom = mean(&|l| l.geom.double_value(&[]));
        assert!(single[0].photo.double_value(&[]) != single[2].photo.double_value(&[]), "the scales must differ");
        assert!((multi.photo.double_value(&[]) - photo).abs() < 1e-6, "photo {} vs {photo}", multi.photo.double_value(&[]));
        assert!((multi.geom.double_value(&[]) - geom).abs() < 1e-6);
        assert_eq!(multi.smooth.double_value(&[]), 0.0);
        assert!((multi.total.double_value(&[]) - (photo + 0.5 * geom)).abs() < 1e-6);
        assert!((multi.mask_fraction - mean(&|l| l.mask_fraction)).abs() < 1e-12);
    }

    #[test]
    fn mask_count_threshold_zeroes_the_terms() {
        let (img, depth, k, _) = setup();
        let cfg = Config::tiny().loss;
        let p = pose_tensor(&Pose::translation([0.1, 0.0, 0.0]), Kind::Double);
        let reference = img.roll([2], [3]);
        let big = direction(&img, &reference, &depth, &depth, &k, &p, &cfg, 1e9, 1.0);
        assert_eq!(big.photo.double_value(&[]), 0.0);
        let small = direction(&img, &reference, &depth, &depth, &k, &p, &cfg, 0.0, 1.0);
        assert!(small.photo.double_value(&[]) > 0.0);
    }
}

#[cfg(test)]
mod world_tests {
    use super::*;
    use crate::config::Config;
    use crate::data::synthetic::{Domain, Sequence};
    use crate::data::tensor::batch;
    use crate::geometry::warp::{k_tensor, pose_tensor};
    use tch::Device;

    /// A rendered pair at `w` × `h` with its ground truth as tensors: (t, t+1, depth t, depth t+1,
    /// t1_from_t, t_from_t1, K). Sky (0) gets a far depth so that its disparity is ~0.
    struct GtPair {
        t: Tensor,
        t1: Tensor,
        dt: Tensor,
        dt1: Tensor,
        p_f: Tensor,
        p_r: Tensor,
        k: crate::geometry::Intrinsics,
    }

    fn gt_pair(name: &str, w: u32, h: u32) -> GtPair {
        let v = Sequence::new(Domain::parse(name).unwrap(), 2, 10).video(4, w, h);
        let depth = |d: &crate::data::DepthMap| {
            let x: Vec<f32> = d.data.iter().map(|&z| if z > 0.0 { z } else { 200.0 }).collect();
            Tensor::from_slice(&x).view([1, 1, h as i64, w as i64])
        };
        let t_from_t1 = v.t_from_t1.unwrap();
        GtPair {
            t: batch(&[&v.t], Device::Cpu).unwrap(),
            t1: batch(&[&v.t1], Device::Cpu).unwrap(),
            dt: depth(v.depth_t.as_ref().unwrap()),
            dt1: depth(v.depth_t1.as_ref().unwrap()),
            p_f: pose_tensor(&t_from_t1.inverse(), Kind::Float),
            p_r: pose_tensor(&t_from_t1, Kind::Float),
            k: v.k.unwrap(),
        }
    }

    /// The objective must prefer the true depth and pose: its value with ground truth is far below
    /// its value with a constant depth or with no motion.
    #[test]
    fn ground_truth_scores_better_than_constant_depth_or_no_motion() {
        let cfg = Config::tiny().loss;
        // (At 96×64 forward driving has too little parallax for the depth to matter much: a
        // residential street scores GT 0.401 vs constant 0.394 there, so it is not asserted.)
        for (name, w, h) in [("rooms", 96, 64), ("office", 96, 64), ("city", 192, 128), ("residential", 192, 128)] {
            let GtPair { t, t1, dt, dt1, p_f, p_r, k } = gt_pair(name, w, h);
            let k = k_tensor(&k, Kind::Float).unsqueeze(0);
            let id = pose_tensor(&crate::geometry::Pose::identity(), Kind::Float);
            let f = |a: &Tensor, b: &Tensor, pf: &Tensor, pr: &Tensor| {
                sfm_loss(&t, &t1, &a.reciprocal(), &b.reciprocal(), &k, pf, pr, &cfg, 0.0, false, 1.0).photo.double_value(&[])
            };
            let gt = f(&dt, &dt1, &p_f, &p_r);
            let median = dt.median().double_value(&[]);
            let c = Tensor::full([1, 1, h as i64, w as i64], median, (Kind::Float, Device::Cpu));
            let constant = f(&c, &c, &p_f, &p_r);
            let still = f(&dt, &dt1, &id, &id);
            eprintln!("{name} {w}x{h}: photo GT {gt:.4}, constant depth {constant:.4}, no motion {still:.4}");
            assert!(gt < constant && gt < still, "{name}: GT {gt} constant {constant} still {still}");
        }
    }

    /// Learned intrinsics can only converge if the objective prefers the true ones: with GT depth
    /// and pose, the photometric term at the true K is below its value at a wrong fx, fy or cx
    /// (measured: rooms 0.261 at GT vs 0.271–0.685 perturbed; on a city street fy/2 ties).
    #[test]
    fn ground_truth_intrinsics_score_best() {
        let cfg = Config::tiny().loss;
        for (name, w, h) in [("rooms", 96, 64), ("office", 96, 64), ("city", 192, 128)] {
            let GtPair { t, t1, dt, dt1, p_f, p_r, k: k0 } = gt_pair(name, w, h);
            let f = |k: &crate::geometry::Intrinsics| {
                let kt = k_tensor(k, Kind::Float).unsqueeze(0);
                let l = sfm_loss(&t, &t1, &dt.reciprocal(), &dt1.reciprocal(), &kt, &p_f, &p_r, &cfg, 0.0, false, 1.0);
                (l.photo.double_value(&[]), l.mask_fraction)
            };
            let gt = f(&k0);
            let mut line = format!("{name}: GT {:.4} (mask {:.2})", gt.0, gt.1);
            for (label, k) in [
                ("fy/2", crate::geometry::Intrinsics { fy: k0.fy * 0.5, ..k0 }),
                ("fy*2", crate::geometry::Intrinsics { fy: k0.fy * 2.0, ..k0 }),
                ("fx/2", crate::geometry::Intrinsics { fx: k0.fx * 0.5, ..k0 }),
                ("fx*2", crate::geometry::Intrinsics { fx: k0.fx * 2.0, ..k0 }),
                ("cx-w/4", crate::geometry::Intrinsics { cx: k0.cx - w as f64 / 4.0, ..k0 }),
                ("cx+w/4", crate::geometry::Intrinsics { cx: k0.cx + w as f64 / 4.0, ..k0 }),
            ] {
                let x = f(&k);
                line.push_str(&format!(", {label} {:.4} (mask {:.2})", x.0, x.1));
                // fy is weakly identified when the camera hardly moves vertically (driving):
                // a tie is allowed there, never a preference for the wrong value.
                if label.starts_with("fy") {
                    assert!(gt.0 <= x.0 + 1e-4, "{name}: {label} scores {} below GT {}", x.0, gt.0);
                } else {
                    assert!(gt.0 < x.0, "{name}: {label} scores {} not above GT {}", x.0, gt.0);
                }
            }
            eprintln!("{line}");
        }
    }
}
