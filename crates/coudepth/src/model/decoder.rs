//! The monodepth2-style disparity decoder: 3×3 reflection-padded convolutions with ELU, nearest
//! 2× upsampling, skip connections, and a sigmoid disparity head at full resolution (with
//! `loss.multi_scale`, also monodepth2's heads at 1/2, 1/4 and 1/8 resolution).

use super::conv::Conv;
use tch::{Tensor, nn};

/// 3×3 convolution with reflection padding 1 and bias.
#[derive(Debug)]
pub struct Conv3x3 {
    conv: Conv,
}

impl Conv3x3 {
    /// A `i` → `o` channel 3×3 convolution under `p` (parameters `p.conv.weight/bias`).
    pub fn new(p: &nn::Path, i: i64, o: i64, bf16: bool) -> Self {
        Conv3x3 { conv: Conv::new(p / "conv", i, o, 3, 1, 0, true, bf16) }
    }
    /// N×i×H×W → N×o×H×W.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.conv.forward(&x.reflection_pad2d([1, 1, 1, 1]))
    }
    /// The bias (o values; shares storage with the parameter).
    pub fn bias(&self) -> Option<Tensor> {
        self.conv.conv.bs.as_ref().map(|b| b.shallow_clone())
    }
}

/// Conv3x3 followed by ELU.
#[derive(Debug)]
pub struct ConvBlock {
    conv: Conv3x3,
}

impl ConvBlock {
    /// A ConvBlock `i` → `o`.
    pub fn new(p: &nn::Path, i: i64, o: i64, bf16: bool) -> Self {
        ConvBlock { conv: Conv3x3::new(p, i, o, bf16) }
    }
    /// N×i×H×W → N×o×H×W.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.conv.forward(x).elu()
    }
}

/// The decoder. Input: the encoder's five taps; output: N×1×H×W sigmoid at input resolution.
#[derive(Debug)]
pub struct DispDecoder {
    up0: Vec<ConvBlock>,
    up1: Vec<ConvBlock>,
    head: Conv3x3,
    /// The scale 1–3 heads (`dispconv_1..3`): built for the multi-scale loss, or for parameter
    /// parity with the authors' decoder (`model.unused_heads`), empty otherwise.
    side_heads: Vec<Conv3x3>,
}

impl DispDecoder {
    /// The full-resolution disparity head's bias (one value).
    pub fn head_bias(&self) -> Option<Tensor> {
        self.head.bias()
    }

    /// `enc` = encoder tap channels (5), `dec` = decoder channels per scale 0..4 (paper:
    /// 16, 32, 64, 128, 256). `side_heads` builds the scale 1–3 heads of the authors' decoder
    /// (used by [`Self::forward_scales`]; without the multi-scale loss only for parameter parity).
    pub fn new(p: &nn::Path, enc: &[i64], dec: &[i64], side_heads: bool, bf16: bool) -> Self {
        let mut up0 = Vec::new();
        let mut up1 = Vec::new();
        for i in (0..5).rev() {
            let cin = if i == 4 { enc[4] } else { dec[i + 1] };
            up0.push(ConvBlock::new(&(p / format!("upconv_{i}_0")), cin, dec[i], bf16));
            let skip = if i > 0 { enc[i - 1] } else { 0 };
            up1.push(ConvBlock::new(&(p / format!("upconv_{i}_1")), dec[i] + skip, dec[i], bf16));
        }
        let head = Conv3x3::new(&(p / "dispconv_0"), dec[0], 1, bf16);
        let side =
            if side_heads { (1..4).map(|s| Conv3x3::new(&(p / format!("dispconv_{s}")), dec[s], 1, bf16)).collect() } else { Vec::new() };
        DispDecoder { up0, up1, head, side_heads: side }
    }

    /// Taps `[f0..f4]` → N×1×H×W sigmoid (H = 2 × f0's height).
    pub fn forward(&self, f: &[Tensor]) -> Tensor {
        self.run(f, false).swap_remove(0)
    }

    /// Taps `[f0..f4]` → the sigmoids of scales 0..=3, N×1×(H/2^s)×(W/2^s) (monodepth2's
    /// multi-scale outputs: the stage-s features through head `dispconv_s`). Only scale 0 when
    /// the side heads were not built.
    pub fn forward_scales(&self, f: &[Tensor]) -> Vec<Tensor> {
        self.run(f, true)
    }

    fn run(&self, f: &[Tensor], all: bool) -> Vec<Tensor> {
        let mut x = f[4].shallow_clone();
        let mut side = Vec::new();
        for (n, i) in (0..5).rev().enumerate() {
            x = self.up0[n].forward(&x);
            let (h, w) = (x.size()[2], x.size()[3]);
            x = x.upsample_nearest2d([h * 2, w * 2], None, None);
            if i > 0 {
                x = Tensor::cat(&[&x, &f[i - 1]], 1);
            }
            x = self.up1[n].forward(&x);
            if all && (1..4).contains(&i) {
                if let Some(head) = self.side_heads.get(i - 1) {
                    side.push(head.forward(&x).sigmoid());
                }
            }
        }
        let mut out = vec![self.head.forward(&x).sigmoid()];
        // Collected from coarse to fine: scale 3 first.
        out.extend(side.into_iter().rev());
        out
    }
}
