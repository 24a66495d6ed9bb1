//! Image warps on tensors, built on libtorch's `grid_sampler` (bilinear, zero padding,
//! `align_corners = false`). Pixel centres sit at integer coordinates: pixel u of a W-wide image
//! has normalised grid coordinate `(2u + 1)/W − 1`, so a shift of Δ pixels is `2Δ/W` in grid units.

use tch::{Kind, Tensor};

/// Normalised grid x coordinate of every column: 1×1×W, `(2u + 1)/W − 1`.
fn base_x(w: i64, opts: (Kind, tch::Device)) -> Tensor {
    (Tensor::arange(w, opts) * 2.0 + 1.0) / (w as f64) - 1.0
}

/// Reconstructs the right view of a rectified stereo pair by sampling the left image at
/// `u + disp·W` (pixels to the right), row by row.
///
/// - `left`: N×C×H×W image (any normalisation).
/// - `disp`: N×1×H×W disparity on the **right** view's grid, as a fraction of the width W.
///
/// Returns N×C×H×W; pixels sampled outside the left image are zero.
pub fn reconstruct_right_from_left(left: &Tensor, disp: &Tensor) -> Tensor {
    let s = left.size();
    let (n, h, w) = (s[0], s[2], s[3]);
    let opts = (left.kind(), left.device());
    let xs = base_x(w, opts).view([1, 1, w]).expand([n, h, w], false);
    let ys = base_x(h, opts).view([1, h, 1]).expand([n, h, w], false);
    // A shift of disp·W pixels is 2·disp in grid units.
    let gx = xs + disp.squeeze_dim(1) * 2.0;
    let grid = Tensor::stack(&[gx, ys], 3);
    left.grid_sampler(&grid, 0, 0, false)
}

/// Samples `image` (N×C×H×W) at pixel coordinates `pix` (N×H×W×2, (u, v) in pixels with centres
/// at integers), bilinear, zero padding. The inverse warp of structure from motion.
pub fn sample_at_pixels(image: &Tensor, pix: &Tensor) -> Tensor {
    let s = image.size();
    let (h, w) = (s[2] as f64, s[3] as f64);
    let u = pix.select(3, 0);
    let v = pix.select(3, 1);
    let gx = (u * 2.0 + 1.0) / w - 1.0;
    let gy = (v * 2.0 + 1.0) / h - 1.0;
    image.grid_sampler(&Tensor::stack(&[gx, gy], 3), 0, 0, false)
}

/// Where every target pixel lands in a reference camera.
///
/// - `depth`: N×1×H×W z-depth of the target view (any unit; the pose's translation in the same).
/// - `k`: intrinsics (pixels) of both views at this resolution, row-major 3×3.
/// - `ref_from_target`: N×3×4 rigid transforms `[R | t]` taking target-camera points into the
///   reference camera.
///
/// Returns `(pix, z)`: N×H×W×2 pixel coordinates (u, v) in the reference image and N×1×H×W the
/// z of the transformed points ("projected depth"), clamped to ≥ 1e-3 before division.
pub fn project_to_reference(depth: &Tensor, k: &Tensor, ref_from_target: &Tensor) -> (Tensor, Tensor) {
    let s = depth.size();
    let (n, h, w) = (s[0], s[2], s[3]);
    let opts = (depth.kind(), depth.device());
    let u = Tensor::arange(w, opts).view([1, 1, w]).expand([1, h, w], false);
    let v = Tensor::arange(h, opts).view([1, h, 1]).expand([1, h, w], false);
    let ones = Tensor::ones([1, h, w], opts);
    let pix = Tensor::cat(&[u, v, ones], 0).view([1, 3, h * w]);
    let k = k.to_kind(depth.kind());
    let k_inv = k.inverse();
    // Rays K⁻¹·[u, v, 1] scaled by depth → points in the target camera (N×3×HW).
    let cam = k_inv.matmul(&pix) * depth.view([n, 1, h * w]);
    let r = ref_from_target.narrow(2, 0, 3);
    let t = ref_from_target.narrow(2, 3, 1);
    let p = r.matmul(&cam) + t;
    let z = p.narrow(1, 2, 1).clamp_min(1e-3);
    let proj = k.matmul(&(&p / &z));
    let uv = proj.narrow(1, 0, 2).view([n, 2, h, w]).permute([0, 2, 3, 1]);
    (uv, z.view([n, 1, h, w]))
}

/// Which projected pixels land inside a `w` × `h` image: `uv` is N×H×W×2 (pixels, centres at
/// integers); a pixel is inside when −margin ≤ u ≤ w − 1 + margin and likewise for v (margin 0.5
/// = anywhere on the image's area). Returns N×1×H×W booleans.
pub fn inside_image(uv: &Tensor, w: i64, h: i64, margin: f64) -> Tensor {
    let (u, v) = (uv.select(3, 0), uv.select(3, 1));
    let (wm, hm) = ((w - 1) as f64 + margin, (h - 1) as f64 + margin);
    u.ge(-margin).logical_and(&u.le(wm)).logical_and(&v.ge(-margin)).logical_and(&v.le(hm)).unsqueeze(1)
}

/// A pose as a 1×3×4 tensor `[R | t]` of `kind`.
pub fn pose_tensor(p: &crate::geometry::Pose, kind: Kind) -> Tensor {
    let m = p.to_3x4();
    Tensor::from_slice(&m).view([1, 3, 4]).to_kind(kind)
}

/// Intrinsics as a 3×3 tensor of `kind`.
pub fn k_tensor(k: &crate::geometry::Intrinsics, kind: Kind) -> Tensor {
    let m = k.matrix();
    let flat: Vec<f64> = m.iter().flatten().copied().collect();
    Tensor::from_slice(&flat).view([3, 3]).to_kind(kind)
}

/// Intrinsics `k` (N×3×3, pixels of a W = `width` image) with the principal point of each
/// sample whose `mirrored` entry (N booleans) is true moved to its left–right mirror,
/// `cx → W − 1 − cx` (integer pixel centres, as [`crate::data::VideoSample::mirrored`]); fx,
/// fy, cy unchanged. Differentiable in `k`: a learned K serves a mirrored pair as the camera
/// that sees the mirrored world.
pub fn mirrored_intrinsics(k: &Tensor, mirrored: &Tensor, width: i64) -> Tensor {
    let n = k.size()[0];
    let cx = k.select(1, 0).select(1, 2);
    let new_cx = (-&cx + (width - 1) as f64).where_self(&mirrored.to_device(k.device()), &cx);
    // Only entry (0, 2) changes: add (new_cx − cx) there.
    let at_cx =
        Tensor::from_slice(&[0.0f64, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).view([1, 3, 3]).to_kind(k.kind()).to_device(k.device());
    k + (new_cx - cx).view([n, 1, 1]) * at_cx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(n: i64, c: i64, h: i64, w: i64) -> Tensor {
        Tensor::randn([n, c, h, w], (Kind::Double, tch::Device::Cpu))
    }

    #[test]
    fn a_known_integer_shift_moves_pixels_exactly() {
        tch::manual_seed(1);
        let (h, w) = (5, 12);
        let left = img(1, 2, h, w);
        let k = 3.0;
        let disp = Tensor::full([1, 1, h, w], k / w as f64, (Kind::Double, tch::Device::Cpu));
        let r = reconstruct_right_from_left(&left, &disp);
        // right(u) = left(u + 3) where u + 3 < W; zero beyond the edge.
        for u in 0..w {
            for v in 0..h {
                for c in 0..2 {
                    let got = r.double_value(&[0, c, v, u]);
                    let want = if u + 3 < w { left.double_value(&[0, c, v, u + 3]) } else { 0.0 };
                    assert!((got - want).abs() < 1e-9, "u={u} v={v}: {got} vs {want}");
                }
            }
        }
    }

    #[test]
    fn half_pixel_shift_averages_neighbours() {
        let left = Tensor::from_slice(&[0.0f64, 2.0, 4.0, 6.0]).view([1, 1, 1, 4]);
        let disp = Tensor::full([1, 1, 1, 4], 0.5 / 4.0, (Kind::Double, tch::Device::Cpu));
        let r = reconstruct_right_from_left(&left, &disp);
        assert!((r.double_value(&[0, 0, 0, 0]) - 1.0).abs() < 1e-12);
        assert!((r.double_value(&[0, 0, 0, 2]) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn gradient_reaches_the_disparity_as_finite_differences_say() {
        tch::manual_seed(2);
        let (h, w) = (4, 10);
        // A smooth image so the bilinear warp is differentiable away from knots.
        let u = Tensor::arange(w, (Kind::Double, tch::Device::Cpu)).view([1, 1, 1, w]);
        let left = (u * 0.7).sin().expand([1, 1, h, w], false).contiguous();
        let disp0 = Tensor::rand([1, 1, h, w], (Kind::Double, tch::Device::Cpu)) * 0.1 + 0.013;
        let wts = Tensor::randn([1, 1, h, w], (Kind::Double, tch::Device::Cpu));
        let f = |d: &Tensor| (reconstruct_right_from_left(&left, d) * &wts).sum(Kind::Double);
        let disp = disp0.copy().set_requires_grad(true);
        f(&disp).backward();
        let g = disp.grad();
        let eps = 1e-6;
        for (v, uu) in [(0, 1), (2, 3), (3, 5), (1, 0)] {
            let mut dp = disp0.copy();
            let mut dm = disp0.copy();
            let x = disp0.double_value(&[0, 0, v, uu]);
            let _ = dp.get(0).get(0).get(v).get(uu).fill_(x + eps);
            let _ = dm.get(0).get(0).get(v).get(uu).fill_(x - eps);
            let fd = (f(&dp).double_value(&[]) - f(&dm).double_value(&[])) / (2.0 * eps);
            let an = g.double_value(&[0, 0, v, uu]);
            assert!((fd - an).abs() < 1e-5 * (1.0 + fd.abs()), "({v},{uu}): fd {fd} vs autograd {an}");
            let _ = (&mut dp, &mut dm);
        }
    }

    #[test]
    fn identity_pose_projects_every_pixel_onto_itself() {
        let k = crate::geometry::Intrinsics { fx: 50.0, fy: 40.0, cx: 7.5, cy: 4.5, width: 16, height: 10 };
        let depth = Tensor::rand([1, 1, 10, 16], (Kind::Double, tch::Device::Cpu)) * 10.0 + 0.5;
        let (uv, z) =
            project_to_reference(&depth, &k_tensor(&k, Kind::Double), &pose_tensor(&crate::geometry::Pose::identity(), Kind::Double));
        assert!((z - &depth).abs().max().double_value(&[]) < 1e-9);
        assert!((uv.double_value(&[0, 3, 5, 0]) - 5.0).abs() < 1e-9);
        assert!((uv.double_value(&[0, 3, 5, 1]) - 3.0).abs() < 1e-9);
    }

    #[test]
    fn a_pure_translation_shifts_by_the_disparity() {
        // Reference camera at +B along x: a point at depth z appears fx·B/z pixels to the left.
        let k = crate::geometry::Intrinsics { fx: 100.0, fy: 100.0, cx: 10.0, cy: 5.0, width: 20, height: 10 };
        let depth = Tensor::full([1, 1, 10, 20], 4.0, (Kind::Double, tch::Device::Cpu));
        let ref_from_target = crate::geometry::Pose::translation([-0.2, 0.0, 0.0]);
        let (uv, _) = project_to_reference(&depth, &k_tensor(&k, Kind::Double), &pose_tensor(&ref_from_target, Kind::Double));
        assert!((uv.double_value(&[0, 2, 12, 0]) - (12.0 - 100.0 * 0.2 / 4.0)).abs() < 1e-9);
    }

    #[test]
    fn sampling_at_integer_pixels_is_identity() {
        tch::manual_seed(3);
        let (h, w) = (3, 4);
        let im = img(1, 1, h, w);
        let u = Tensor::arange(w, (Kind::Double, tch::Device::Cpu)).view([1, 1, w]).expand([1, h, w], false);
        let v = Tensor::arange(h, (Kind::Double, tch::Device::Cpu)).view([1, h, 1]).expand([1, h, w], false);
        let out = sample_at_pixels(&im, &Tensor::stack(&[u, v], 3));
        assert!((out - &im).abs().max().double_value(&[]) < 1e-12);
    }

    #[test]
    fn mirrored_intrinsics_move_only_the_flagged_principal_points() {
        use crate::geometry::Intrinsics;
        let a = Intrinsics { fx: 50.0, fy: 60.0, cx: 40.0, cy: 30.0, width: 96, height: 64 };
        let b = Intrinsics { fx: 55.0, fy: 65.0, cx: 47.5, cy: 31.5, width: 96, height: 64 };
        let k = Tensor::stack(&[k_tensor(&a, Kind::Double), k_tensor(&b, Kind::Double)], 0).set_requires_grad(true);
        let m = mirrored_intrinsics(&k, &Tensor::from_slice(&[true, false]), 96);
        // By hand: 95 − 40 = 55 for the mirrored one; the centred one's 47.5 would stay 47.5 anyway.
        let expect = [[50.0, 0.0, 55.0, 0.0, 60.0, 30.0, 0.0, 0.0, 1.0], [55.0, 0.0, 47.5, 0.0, 65.0, 31.5, 0.0, 0.0, 1.0]];
        for (i, e) in expect.iter().enumerate() {
            let got = Vec::<f64>::try_from(m.get(i as i64).flatten(0, -1)).unwrap();
            assert_eq!(&got[..], &e[..], "sample {i}");
        }
        // d cx' / d cx = −1 where mirrored, +1 where not; the other entries pass through.
        m.select(1, 0).select(1, 2).sum(Kind::Double).backward();
        let g = Vec::<f64>::try_from(k.grad().flatten(0, -1)).unwrap();
        assert_eq!(g[2], -1.0);
        assert_eq!(g[9 + 2], 1.0);
        assert_eq!(g.iter().map(|x| x.abs()).sum::<f64>(), 2.0);
    }
}
