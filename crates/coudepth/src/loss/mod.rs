//! Self-supervised losses: SSIM, the photometric term, edge-aware smoothness (METHOD.md §2.1),
//! and the stereo objective (§2.2).

pub mod sfm;
pub mod stereo;

use tch::{Kind, Tensor};

/// SSIM constant C1 = 0.01².
pub const C1: f64 = 0.01 * 0.01;
/// SSIM constant C2 = 0.03².
pub const C2: f64 = 0.03 * 0.03;

fn mean3(x: &Tensor) -> Tensor {
    x.reflection_pad2d([1, 1, 1, 1]).avg_pool2d([3, 3], [1, 1], [0, 0], false, true, None::<i64>)
}

/// The SSIM term `clamp((1 − SSIM)/2, 0, 1)` per pixel and channel: 3×3 mean filter after
/// reflection padding 1, C1 = 0.01², C2 = 0.03². `x`, `y`: N×C×H×W; returns N×C×H×W.
pub fn ssim_term(x: &Tensor, y: &Tensor) -> Tensor {
    let mx = mean3(x);
    let my = mean3(y);
    let sx = mean3(&(x * x)) - &mx * &mx;
    let sy = mean3(&(y * y)) - &my * &my;
    let sxy = mean3(&(x * y)) - &mx * &my;
    let n = (&mx * &my * 2.0 + C1) * (sxy * 2.0 + C2);
    let d = (&mx * &mx + &my * &my + C1) * (sx + sy + C2);
    let s: Tensor = n / d;
    let t: Tensor = (1.0 - s) / 2.0;
    t.clamp(0.0, 1.0)
}

/// Photometric error map `β_p·|a − b| + β_ss·SSIM-term(a, b)`, N×C×H×W.
pub fn photometric(a: &Tensor, b: &Tensor, l1_weight: f64, ssim_weight: f64) -> Tensor {
    (a - b).abs() * l1_weight + ssim_term(a, b) * ssim_weight
}

/// Edge-aware smoothness of a disparity map `disp` (N×1×H×W) with edge weights from `image`
/// (N×C×H×W): on `d / (mean(d) + 1e-7)` (mean per sample),
/// `mean(|∂x d|·exp(−mean_c|∂x I|)) + mean(|∂y d|·exp(−mean_c|∂y I|))`. A scalar.
pub fn edge_aware_smoothness(disp: &Tensor, image: &Tensor) -> Tensor {
    let mean = disp.mean_dim(&[2i64, 3][..], true, Kind::Float);
    let d = disp / (mean + 1e-7);
    let s = d.size();
    let (h, w) = (s[2], s[3]);
    let dx = (d.narrow(3, 0, w - 1) - d.narrow(3, 1, w - 1)).abs();
    let dy = (d.narrow(2, 0, h - 1) - d.narrow(2, 1, h - 1)).abs();
    let ix = (image.narrow(3, 0, w - 1) - image.narrow(3, 1, w - 1)).abs().mean_dim(1, true, Kind::Float);
    let iy = (image.narrow(2, 0, h - 1) - image.narrow(2, 1, h - 1)).abs().mean_dim(1, true, Kind::Float);
    (dx * (-ix).exp()).mean(Kind::Float) + (dy * (-iy).exp()).mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    const F: (Kind, Device) = (Kind::Double, Device::Cpu);

    #[test]
    fn ssim_of_identical_images_is_perfect() {
        tch::manual_seed(0);
        let x = Tensor::randn([2, 3, 8, 9], F);
        assert!(ssim_term(&x, &x).abs().max().double_value(&[]) < 1e-12);
    }

    #[test]
    fn ssim_of_two_constant_images_has_its_closed_form() {
        // σ = 0 everywhere: SSIM = (2ab + C1)/(a² + b² + C1).
        let (a, b) = (0.3, -0.5);
        let x = Tensor::full([1, 1, 5, 5], a, F);
        let y = Tensor::full([1, 1, 5, 5], b, F);
        let ssim = (2.0 * a * b + C1) / (a * a + b * b + C1);
        let want = ((1.0 - ssim) / 2.0).clamp(0.0, 1.0);
        let got = ssim_term(&x, &y);
        assert!((got - want).abs().max().double_value(&[]) < 1e-12);
    }

    #[test]
    fn ssim_matches_a_direct_window_computation() {
        // An independent, loop-based SSIM at an interior pixel (no padding involved).
        tch::manual_seed(4);
        let x = Tensor::rand([1, 1, 6, 6], F);
        let y = Tensor::rand([1, 1, 6, 6], F);
        let (v0, u0) = (2, 3);
        let mut wx = Vec::new();
        let mut wy = Vec::new();
        for dv in -1..=1 {
            for du in -1..=1 {
                wx.push(x.double_value(&[0, 0, v0 + dv, u0 + du]));
                wy.push(y.double_value(&[0, 0, v0 + dv, u0 + du]));
            }
        }
        let m = |v: &[f64]| v.iter().sum::<f64>() / 9.0;
        let (mx, my) = (m(&wx), m(&wy));
        let sx = wx.iter().map(|a| a * a).sum::<f64>() / 9.0 - mx * mx;
        let sy = wy.iter().map(|a| a * a).sum::<f64>() / 9.0 - my * my;
        let sxy = wx.iter().zip(&wy).map(|(a, b)| a * b).sum::<f64>() / 9.0 - mx * my;
        let s = (2.0 * mx * my + C1) * (2.0 * sxy + C2) / ((mx * mx + my * my + C1) * (sx + sy + C2));
        let want = ((1.0 - s) / 2.0).clamp(0.0, 1.0);
        let got = ssim_term(&x, &y).double_value(&[0, 0, v0, u0]);
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    }

    #[test]
    fn smoothness_of_constant_and_ramp() {
        let img = Tensor::zeros([1, 3, 4, 6], (Kind::Float, Device::Cpu));
        let c = Tensor::full([1, 1, 4, 6], 0.2, (Kind::Float, Device::Cpu));
        assert!(edge_aware_smoothness(&c, &img).double_value(&[]).abs() < 1e-7);
        // d(u) = u + 1 on a flat image: d/mean(d) has |∂x| = 1/mean = 1/3.5 everywhere, ∂y = 0.
        let w = 6;
        let ramp = (Tensor::arange(w, (Kind::Float, Device::Cpu)) + 1.0).view([1, 1, 1, w]).expand([1, 1, 4, w], false);
        let got = edge_aware_smoothness(&ramp, &img).double_value(&[]);
        assert!((got - 1.0 / 3.5).abs() < 1e-6, "{got}");
        // A strong image edge at every column down-weights the x term by exp(-1).
        let stripes = (Tensor::arange(w, (Kind::Float, Device::Cpu)).view([1, 1, 1, w]).expand([1, 3, 4, w], false)).contiguous();
        let got = edge_aware_smoothness(&ramp, &stripes).double_value(&[]);
        assert!((got - (-1.0f64).exp() / 3.5).abs() < 1e-6, "{got}");
    }

    #[test]
    fn photometric_weights_combine_l1_and_ssim() {
        let a = Tensor::full([1, 1, 3, 3], 0.5, F);
        let b = Tensor::full([1, 1, 3, 3], 0.1, F);
        let ssim = (2.0 * 0.05 + C1) / (0.25 + 0.01 + C1);
        let want = 0.15 * 0.4 + 0.85 * (1.0 - ssim) / 2.0;
        let got = photometric(&a, &b, 0.15, 0.85).double_value(&[0, 0, 1, 1]);
        assert!((got - want).abs() < 1e-12);
    }
}
