//! The HRNet encoder of DiffNet (Wang et al. 2020, "Deep High-Resolution Representation
//! Learning"; HRNet-18 = width 18), built from the architecture's description:
//! - stem: two 3×3 stride-2 convolutions (C → stem → stem, BN, ReLU) to H/4;
//! - stage 1: `blocks` bottleneck blocks (planes = stem, 4× expansion) at H/4;
//! - stages 2, 3, 4: 2, 3, 4 parallel branches at H/4 … H/32 of width w, 2w, 4w, 8w, each a
//!   chain of `blocks` basic blocks; every module ends by fusing all branches into each
//!   (higher resolution from lower: 1×1 conv + BN then bilinear upsampling; lower from higher:
//!   3×3 stride-2 conv + BN per halving, ReLU between), sum, ReLU;
//! - transitions add a branch at the next lower resolution (3×3 stride-2 conv from the lowest
//!   one) and change channels where they differ (3×3 conv).
//!
//! DiffNet's decoder reads the features at every stage, not only the last one (see
//! [`HrFeatures`]). Not ImageNet-initialised (METHOD.md §1.3).

use super::conv::Conv;
use super::resnet::{BasicBlock, conv};
use crate::config::HrnetConfig;
use tch::{Tensor, nn};

/// Conv + batch norm.
#[derive(Debug)]
struct ConvBn {
    conv: Conv,
    bn: nn::BatchNorm,
}

impl ConvBn {
    fn new(p: &nn::Path, i: i64, o: i64, k: i64, stride: i64, bf16: bool) -> Self {
        ConvBn { conv: conv(&(p / "0"), i, o, k, stride, k / 2, bf16), bn: nn::batch_norm2d(p / "1", o, Default::default()) }
    }
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.conv.forward(x).apply_t(&self.bn, train)
    }
}

/// ResNet's bottleneck: 1×1 (i → planes), 3×3, 1×1 (planes → 4·planes), projection shortcut
/// when the channels change.
#[derive(Debug)]
struct Bottleneck {
    c1: ConvBn,
    c2: ConvBn,
    c3: ConvBn,
    down: Option<ConvBn>,
}

impl Bottleneck {
    fn new(p: &nn::Path, i: i64, planes: i64, bf16: bool) -> Self {
        let o = 4 * planes;
        Bottleneck {
            c1: ConvBn::new(&(p / "conv1"), i, planes, 1, 1, bf16),
            c2: ConvBn::new(&(p / "conv2"), planes, planes, 3, 1, bf16),
            c3: ConvBn::new(&(p / "conv3"), planes, o, 1, 1, bf16),
            down: (i != o).then(|| ConvBn::new(&(p / "downsample"), i, o, 1, 1, bf16)),
        }
    }
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let y = self.c1.forward_t(x, train).relu();
        let y = self.c2.forward_t(&y, train).relu();
        let y = self.c3.forward_t(&y, train);
        let s = match &self.down {
            Some(d) => d.forward_t(x, train),
            None => x.shallow_clone(),
        };
        (y + s).relu()
    }
}

/// How branch j reaches branch i in a fuse layer.
#[derive(Debug)]
enum Fuse {
    /// j = i.
    Same,
    /// j > i (lower resolution): 1×1 conv + BN to i's channels, bilinear upsampling.
    Up(ConvBn),
    /// j < i: (i − j) 3×3 stride-2 conv + BN, ReLU after all but the last.
    Down(Vec<ConvBn>),
}

/// One multi-resolution module: branches of basic blocks, then the fuse layers.
#[derive(Debug)]
struct HrModule {
    branches: Vec<Vec<BasicBlock>>,
    fuse: Vec<Vec<Fuse>>,
}

impl HrModule {
    fn new(p: &nn::Path, widths: &[i64], blocks: usize, bf16: bool) -> Self {
        let branches = widths
            .iter()
            .enumerate()
            .map(|(b, &w)| (0..blocks).map(|k| BasicBlock::new(&(p / "branches" / b / k), w, w, 1, false, bf16)).collect())
            .collect();
        let mut fuse = Vec::new();
        for i in 0..widths.len() {
            let mut row = Vec::new();
            for j in 0..widths.len() {
                let fp = p / "fuse_layers" / i / j;
                row.push(if j == i {
                    Fuse::Same
                } else if j > i {
                    Fuse::Up(ConvBn::new(&fp, widths[j], widths[i], 1, 1, bf16))
                } else {
                    Fuse::Down(
                        (0..i - j)
                            .map(|k| {
                                let o = if k == i - j - 1 { widths[i] } else { widths[j] };
                                ConvBn::new(&(&fp / k), widths[j], o, 3, 2, bf16)
                            })
                            .collect(),
                    )
                });
            }
            fuse.push(row);
        }
        HrModule { branches, fuse }
    }

    fn forward_t(&self, xs: &[Tensor], train: bool) -> Vec<Tensor> {
        let ys: Vec<Tensor> =
            self.branches.iter().zip(xs).map(|(b, x)| b.iter().fold(x.shallow_clone(), |h, blk| blk.forward_t(&h, train))).collect();
        let mut out = Vec::with_capacity(ys.len());
        for (i, row) in self.fuse.iter().enumerate() {
            let size = ys[i].size();
            let mut acc = ys[i].shallow_clone();
            for (j, f) in row.iter().enumerate() {
                let contribution = match f {
                    Fuse::Same => continue,
                    Fuse::Up(c) => c.forward_t(&ys[j], train).upsample_bilinear2d([size[2], size[3]], true, None, None),
                    Fuse::Down(chain) => {
                        let mut h = ys[j].shallow_clone();
                        for (k, c) in chain.iter().enumerate() {
                            h = c.forward_t(&h, train);
                            if k + 1 < chain.len() {
                                h = h.relu();
                            }
                        }
                        h
                    }
                };
                acc = acc + contribution;
            }
            out.push(acc.relu());
        }
        out
    }
}

/// A transition into a stage: per output branch, `None` (same channels), a 3×3 conv + BN + ReLU
/// (other channels), or for the new branch a 3×3 stride-2 conv + BN + ReLU from the lowest one.
#[derive(Debug)]
struct Transition {
    paths: Vec<Option<ConvBn>>,
}

impl Transition {
    fn new(p: &nn::Path, pre: &[i64], cur: &[i64], bf16: bool) -> Self {
        let paths = cur
            .iter()
            .enumerate()
            .map(|(i, &c)| match pre.get(i) {
                Some(&q) if q == c => None,
                Some(&q) => Some(ConvBn::new(&(p / i), q, c, 3, 1, bf16)),
                None => Some(ConvBn::new(&(p / i), pre[pre.len() - 1], c, 3, 2, bf16)),
            })
            .collect();
        Transition { paths }
    }

    fn forward_t(&self, xs: &[Tensor], train: bool) -> Vec<Tensor> {
        self.paths
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let x = &xs[i.min(xs.len() - 1)];
                match p {
                    Some(c) => c.forward_t(x, train).relu(),
                    None => x.shallow_clone(),
                }
            })
            .collect()
    }
}

/// The encoder's features as DiffNet's decoder reads them (w = `hrnet.width`, s = `hrnet.stem`):
/// every tensor N×C×h×w with the resolution its field names.
pub struct HrFeatures {
    /// After the first stem convolution: s @ H/2.
    pub h2: Tensor,
    /// At H/4: the stem's output (s channels), then branch 0 after stages 2, 3, 4 (w each).
    pub h4: Vec<Tensor>,
    /// At H/8: branch 1 after stages 2, 3, 4 (2w each).
    pub h8: Vec<Tensor>,
    /// At H/16: branch 2 after stages 3, 4 (4w each).
    pub h16: Vec<Tensor>,
    /// At H/32: branch 3 after stage 4 (8w).
    pub h32: Tensor,
}

/// The HRNet encoder.
#[derive(Debug)]
pub struct HrnetEncoder {
    conv1: ConvBn,
    conv2: ConvBn,
    layer1: Vec<Bottleneck>,
    transitions: Vec<Transition>,
    stages: Vec<Vec<HrModule>>,
}

impl HrnetEncoder {
    /// Builds the encoder under `p` for `in_channels` inputs (3, or 6 for stereo).
    pub fn new(p: &nn::Path, in_channels: i64, cfg: &HrnetConfig, bf16: bool) -> Self {
        let (w, s) = (cfg.width, cfg.stem);
        let conv1 = ConvBn::new(&(p / "conv1"), in_channels, s, 3, 2, bf16);
        let conv2 = ConvBn::new(&(p / "conv2"), s, s, 3, 2, bf16);
        let layer1 = (0..cfg.blocks).map(|k| Bottleneck::new(&(p / "layer1" / k), if k == 0 { s } else { 4 * s }, s, bf16)).collect();
        let mut pre = vec![4 * s];
        let mut transitions = Vec::new();
        let mut stages = Vec::new();
        for (st, &modules) in cfg.modules.iter().enumerate() {
            let widths: Vec<i64> = (0..st + 2).map(|b| w << b).collect();
            transitions.push(Transition::new(&(p / format!("transition{}", st + 1)), &pre, &widths, bf16));
            let sp = p / format!("stage{}", st + 2);
            stages.push((0..modules).map(|m| HrModule::new(&(&sp / m), &widths, cfg.blocks, bf16)).collect());
            pre = widths;
        }
        HrnetEncoder { conv1, conv2, layer1, transitions, stages }
    }

    /// The features of normalised N×C×H×W input (H, W multiples of 32).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> HrFeatures {
        let h2 = self.conv1.forward_t(x, train).relu();
        let stem = self.conv2.forward_t(&h2, train).relu();
        let mut h = stem.shallow_clone();
        for b in &self.layer1 {
            h = b.forward_t(&h, train);
        }
        let mut xs = vec![h];
        let (mut h4, mut h8, mut h16) = (vec![stem], Vec::new(), Vec::new());
        for (t, stage) in self.transitions.iter().zip(&self.stages) {
            xs = t.forward_t(&xs, train);
            for m in stage {
                xs = m.forward_t(&xs, train);
            }
            h4.push(xs[0].shallow_clone());
            h8.push(xs[1].shallow_clone());
            if let Some(x) = xs.get(2) {
                h16.push(x.shallow_clone());
            }
        }
        let h32 = xs[xs.len() - 1].shallow_clone();
        HrFeatures { h2, h4, h8, h16, h32 }
    }
}
