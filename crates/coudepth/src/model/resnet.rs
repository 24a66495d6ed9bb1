//! ResNet encoder (ResNet18 by default) with torchvision parameter names, returning the five
//! feature taps f0..f4 at H/2, H/4, H/8, H/16, H/32; optionally with a CBAM attention module
//! in every block (DiffNet's pose network).

use super::attention::Cbam;
use super::conv::Conv;
use tch::{Tensor, nn};

/// A bias-free convolution (every convolution of ResNet and HRNet is followed by batch norm).
pub(crate) fn conv(p: &nn::Path, i: i64, o: i64, k: i64, stride: i64, padding: i64, bf16: bool) -> Conv {
    Conv::new(p.clone(), i, o, k, stride, padding, false, bf16)
}

/// The residual block of two 3×3 convolutions (ResNet18/34, HRNet's branches); with `cbam`,
/// CBAM gates the residual branch before the sum (Woo et al. 2018, Fig. 3).
#[derive(Debug)]
pub(crate) struct BasicBlock {
    conv1: Conv,
    bn1: nn::BatchNorm,
    conv2: Conv,
    bn2: nn::BatchNorm,
    down: Option<(Conv, nn::BatchNorm)>,
    cbam: Option<Cbam>,
}

impl BasicBlock {
    /// `i` → `o` channels at `stride`; a 1×1 projection on the shortcut when the shape changes.
    pub(crate) fn new(p: &nn::Path, i: i64, o: i64, stride: i64, cbam: bool, bf16: bool) -> Self {
        let down = if stride != 1 || i != o {
            Some((
                conv(&(p / "downsample" / "0"), i, o, 1, stride, 0, bf16),
                nn::batch_norm2d(p / "downsample" / "1", o, Default::default()),
            ))
        } else {
            None
        };
        BasicBlock {
            conv1: conv(&(p / "conv1"), i, o, 3, stride, 1, bf16),
            bn1: nn::batch_norm2d(p / "bn1", o, Default::default()),
            conv2: conv(&(p / "conv2"), o, o, 3, 1, 1, bf16),
            bn2: nn::batch_norm2d(p / "bn2", o, Default::default()),
            down,
            cbam: cbam.then(|| Cbam::new(&(p / "cbam"), o, bf16)),
        }
    }

    /// N×i×H×W → N×o×H/stride×W/stride.
    pub(crate) fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut y = self.conv2.forward(&self.conv1.forward(x).apply_t(&self.bn1, train).relu()).apply_t(&self.bn2, train);
        if let Some(c) = &self.cbam {
            y = c.forward(&y);
        }
        let s = match &self.down {
            Some((c, b)) => c.forward(x).apply_t(b, train),
            None => x.shallow_clone(),
        };
        (y + s).relu()
    }
}

/// The encoder. Input N×C×H×W normalised images; output taps
/// `[f0 (c0 @ H/2), f1 (c1 @ H/4), f2 (c2 @ H/8), f3 (c3 @ H/16), f4 (c4 @ H/32)]`.
#[derive(Debug)]
pub struct ResNetEncoder {
    conv1: Conv,
    bn1: nn::BatchNorm,
    layers: Vec<Vec<BasicBlock>>,
    /// Channels of the five taps.
    pub channels: Vec<i64>,
}

impl ResNetEncoder {
    /// `channels` = [stem, stage1..4] (ResNet18: 64, 64, 128, 256, 512); `blocks` per stage
    /// (ResNet18: 2, 2, 2, 2). `cbam` puts a CBAM module in every block.
    pub fn new(p: &nn::Path, in_channels: i64, channels: &[i64], blocks: &[usize], cbam: bool, bf16: bool) -> Self {
        let conv1 = conv(&(p / "conv1"), in_channels, channels[0], 7, 2, 3, bf16);
        let bn1 = nn::batch_norm2d(p / "bn1", channels[0], Default::default());
        let mut layers = Vec::new();
        let mut c_in = channels[0];
        for s in 0..4 {
            let c_out = channels[s + 1];
            let stride = if s == 0 { 1 } else { 2 };
            let lp = p / format!("layer{}", s + 1);
            let mut v = Vec::new();
            for b in 0..blocks[s] {
                v.push(BasicBlock::new(
                    &(&lp / b.to_string()),
                    if b == 0 { c_in } else { c_out },
                    c_out,
                    if b == 0 { stride } else { 1 },
                    cbam,
                    bf16,
                ));
            }
            c_in = c_out;
            layers.push(v);
        }
        ResNetEncoder { conv1, bn1, layers, channels: channels.to_vec() }
    }

    /// The five feature taps (see the type's docs).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Vec<Tensor> {
        let f0 = self.conv1.forward(x).apply_t(&self.bn1, train).relu();
        let mut feats = vec![f0.shallow_clone()];
        let mut h = f0.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        for layer in &self.layers {
            for b in layer {
                h = b.forward_t(&h, train);
            }
            feats.push(h.shallow_clone());
        }
        feats
    }
}
