//! A 1-D correlation (cost) volume in front of the stereo disparity network
//! (`model.stereo_input = "correlation"`, DispNetC-style; not the paper's network).
//!
//! The paper's stereo network sees concat(left, right) and must learn to match through its
//! first convolutions; at the demo's 96-pixel width a 7×7 stride-2 stem sees shifts of a few
//! pixels only, and the network under-fits (issue 17: the photometric loss is lower at the true
//! disparity than at its prediction). Here a small shared feature network (two 3×3 ConvBlocks,
//! [`FEATURE_CHANNELS`] channels, unit-normalised over channels) runs on each view, and for each
//! of [`SHIFTS`] disparities s_k = k/(SHIFTS−1)·max_disp·W (pixels, k = 0..SHIFTS−1) the
//! channel-summed product of the right features at column u with the left features at column
//! u + s_k (the match of a right pixel lies to its right in the left view, METHOD.md §2.2;
//! linear interpolation between columns, zero beyond the border) becomes one input channel.
//! The features and the correlation run at half resolution (each view 2×2-averaged; a quarter of
//! the work, measured: 144 s against 222 s for a tiny pre-training at full resolution, and no
//! worse), the volume is made zero-mean over the shifts (which match best, not how bright) and
//! upsampled bilinearly to the input's size. The shifts are width fractions, so the network runs
//! at any resolution.

use super::decoder::ConvBlock;
use tch::{Kind, Tensor, nn};

/// Number of disparity hypotheses (input channels added to the encoder's 6).
pub const SHIFTS: i64 = 32;
/// Channels of the matching features.
pub const FEATURE_CHANNELS: i64 = 16;

/// The feature network and the correlation over [`SHIFTS`] disparities.
#[derive(Debug)]
pub struct CostVolume {
    features: Vec<ConvBlock>,
    max_disp: f64,
}

impl CostVolume {
    /// Under path `p` (`p.feat_0`, `p.feat_1`), for disparities up to `max_disp` (width fraction).
    pub fn new(p: &nn::Path, max_disp: f64, bf16: bool) -> Self {
        let features = vec![
            ConvBlock::new(&(p / "feat_0"), 3, FEATURE_CHANNELS, bf16),
            ConvBlock::new(&(p / "feat_1"), FEATURE_CHANNELS, FEATURE_CHANNELS, bf16),
        ];
        CostVolume { features, max_disp }
    }

    /// Channels the encoder sees: the 6 image channels and the [`SHIFTS`] correlations.
    pub fn out_channels() -> i64 {
        6 + SHIFTS
    }

    /// N×6×H×W concat(left, right) (normalised images; H, W even) → N×(6+SHIFTS)×H×W: the
    /// input followed by the zero-mean correlations at shifts s_k (fp32).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let (n, h, w) = (x.size()[0], x.size()[2], x.size()[3]);
        // Features at half resolution (2×2 average of each view): a quarter of the work.
        let views = Tensor::cat(&[x.narrow(1, 0, 3), x.narrow(1, 3, 3)], 0).avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None);
        let mut f = views;
        for c in &self.features {
            f = c.forward(&f);
        }
        let f = unit_channels(&f.to_kind(Kind::Float));
        let (left, right) = (f.narrow(0, 0, n), f.narrow(0, n, n));
        let half_w = (w / 2) as f64;
        let shifts: Vec<f64> = (0..SHIFTS).map(|k| k as f64 / (SHIFTS - 1) as f64 * self.max_disp * half_w).collect();
        let c = correlation(&right, &left, &shifts);
        let c = &c - c.mean_dim([1i64].as_slice(), true, Kind::Float);
        let c = c.upsample_bilinear2d([h, w], false, None, None);
        Tensor::cat(&[x.to_kind(Kind::Float), c], 1)
    }
}

/// `f` divided by its L2 norm over channels (N×C×H×W; ε = 1e-6), so a correlation is a cosine.
fn unit_channels(f: &Tensor) -> Tensor {
    f / (f.square().sum_dim_intlist([1i64].as_slice(), true, Kind::Float).sqrt() + 1e-6)
}

/// Σ_c right(c, v, u)·left(c, v, u + k) for an integer k ≥ 0, zero where u + k ≥ W.
/// N×C×H×W each → N×1×H×W. The product is taken between column views of the two inputs
/// (no shifted copy) and only the one-channel sum is padded, so autograd keeps no C-channel
/// tensor per shift: the volume's memory grows with the shifts by one channel each, not C.
fn integer_correlation(right: &Tensor, left: &Tensor, k: i64) -> Tensor {
    let s = right.size();
    let w = s[3];
    if k >= w {
        return Tensor::zeros([s[0], 1, s[2], s[3]], (right.kind(), right.device()));
    }
    let product = right.narrow(3, 0, w - k) * left.narrow(3, k, w - k);
    product.sum_dim_intlist([1i64].as_slice(), true, Kind::Float).constant_pad_nd([0, k])
}

/// The correlation volume: channel k = Σ_c right(c, v, u)·left(c, v, u + s_k) with `left`
/// interpolated linearly between columns (zero beyond the last), for shifts `s_k ≥ 0` in
/// pixels. N×C×H×W each → N×len(shifts)×H×W. The correlation is linear in `left`, so each
/// fractional shift is the linear blend of the two integer-shift correlations around it.
pub fn correlation(right: &Tensor, left: &Tensor, shifts: &[f64]) -> Tensor {
    let max_k = shifts.iter().fold(0.0f64, |m, &s| m.max(s)).floor() as i64 + 1;
    let ints: Vec<Tensor> = (0..=max_k).map(|k| integer_correlation(right, left, k)).collect();
    let chans: Vec<Tensor> = shifts
        .iter()
        .map(|&s| {
            let s = s.max(0.0);
            let k0 = s.floor() as usize;
            let a = s - k0 as f64;
            &ints[k0] * (1.0 - a) + &ints[k0 + 1] * a
        })
        .collect();
    Tensor::cat(&chans, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn an_integer_shift_is_found_where_the_views_match() {
        // Unit features on the left; the right view is the left moved by 3 columns, so right(u)
        // = left(u + 3): the correlation at shift 3 is |f|² = 1 wherever u + 3 < W, and every other
        // shift gives a cosine of two independent random unit vectors (< 1).
        tch::manual_seed(3);
        let left = unit_channels(&Tensor::randn([1, 8, 2, 12], (Kind::Float, Device::Cpu)));
        let right = left.narrow(3, 3, 9).constant_pad_nd([0, 3]);
        let c = correlation(&right, &left, &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(c.size(), vec![1, 6, 2, 12]);
        for u in 0..9 {
            assert!(close(c.double_value(&[0, 3, 1, u]), 1.0, 1e-5), "u = {u}");
            let best = c.select(3, u).select(2, 1).select(0, 0).argmax(0, false).int64_value(&[]);
            assert_eq!(best, 3, "u = {u}");
        }
        // Beyond the border (u + 3 ≥ 12) the left view has nothing: zero.
        for u in 9..12 {
            assert_eq!(c.double_value(&[0, 3, 0, u]), 0.0, "u = {u}");
        }
    }

    #[test]
    fn a_fractional_shift_interpolates_the_left_view_linearly() {
        // One channel, left(u) = u + 1 (a ramp, exact under linear interpolation), right = 1:
        // the correlation at shift 2.5 is left(u + 2.5) = u + 3.5 where u + 3 ≤ W − 1; at the
        // last column before the border (u + 2 = W − 1) it is half of left(W − 1) = W / 2.
        let w = 8;
        let left = Tensor::arange(w, (Kind::Float, Device::Cpu)).view([1, 1, 1, w]) + 1.0;
        let right = Tensor::ones([1, 1, 1, w], (Kind::Float, Device::Cpu));
        let c = correlation(&right, &left, &[2.5, 0.0]);
        for u in 0..(w - 3) {
            assert!(close(c.double_value(&[0, 0, 0, u]), u as f64 + 3.5, 1e-5), "u = {u}");
            assert!(close(c.double_value(&[0, 1, 0, u]), u as f64 + 1.0, 1e-5), "u = {u}");
        }
        assert!(close(c.double_value(&[0, 0, 0, w - 3]), w as f64 / 2.0, 1e-5));
        assert_eq!(c.double_value(&[0, 0, 0, w - 1]), 0.0);
    }

    #[test]
    fn the_volume_peaks_at_the_true_disparity_is_zero_mean_and_passes_gradients() {
        // The same image in both views: the true disparity is 0, and at half resolution the
        // shift-0 cosine is a feature vector with itself (1) while every other shift compares
        // different columns (< 1); the bilinear upsampling blends volumes that all peak at
        // channel 0, so the full-resolution volume peaks there at every pixel.
        tch::manual_seed(5);
        let vs = nn::VarStore::new(Device::Cpu);
        let cv = CostVolume::new(&vs.root(), 0.25, false);
        let img = Tensor::randn([2, 3, 32, 64], (Kind::Float, Device::Cpu));
        let x = Tensor::cat(&[&img, &img], 1);
        let y = cv.forward(&x);
        assert_eq!(y.size(), vec![2, CostVolume::out_channels(), 32, 64]);
        // The images pass through unchanged.
        assert_eq!((y.narrow(1, 0, 6) - &x).abs().max().double_value(&[]), 0.0);
        let vol = y.narrow(1, 6, SHIFTS);
        let best = vol.argmax(1, false);
        assert_eq!(best.ne(0).sum(Kind::Int64).int64_value(&[]), 0, "the volume peaks away from the true disparity");
        // Zero mean over the shifts at every pixel.
        assert!(vol.mean_dim([1i64].as_slice(), false, Kind::Float).abs().max().double_value(&[]) < 1e-5);
        // Gradients reach the feature network through the correlations.
        let other = Tensor::cat(&[&img, &img.roll([2], [3])], 1);
        cv.forward(&other).narrow(1, 6, SHIFTS).square().sum(Kind::Float).backward();
        let g: f64 = vs.trainable_variables().iter().map(|v| v.grad().abs().sum(Kind::Float).double_value(&[])).sum();
        assert!(g > 0.0);
    }
}
