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
    fn sampling_at_integer_pixels_is_identity() {
        tch::manual_seed(3);
        let (h, w) = (3, 4);
        let im = img(1, 1, h, w);
        let u = Tensor::arange(w, (Kind::Double, tch::Device::Cpu)).view([1, 1, w]).expand([1, h, w], false);
        let v = Tensor::arange(h, (Kind::Double, tch::Device::Cpu)).view([1, h, 1]).expand([1, h, w], false);
        let out = sample_at_pixels(&im, &Tensor::stack(&[u, v], 3));
        assert!((out - &im).abs().max().double_value(&[]) < 1e-12);
    }
}
