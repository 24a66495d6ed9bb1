//! DiffNet (Zhou, Greenwood, Taylor, BMVC 2021, "Self-supervised monocular depth estimation
//! with internal feature fusion"): the HRNet encoder and a high-resolution decoder whose fusion
//! modules join a coarser decoder feature with **all** encoder features of the next finer
//! resolution (from every HRNet stage), re-weighted by channel attention.
//!
//! Decoder, with decoder channels d0..d4 (paper: 16, 32, 64, 128, 256), HRNet width w and stem s:
//! - fusion at H/16: upsample(h32 (8w)) ‖ h16 (2 × 4w) → d4;
//! - fusion at H/8: upsample(·) ‖ h8 (3 × 2w) → d3;
//! - fusion at H/4: upsample(·) ‖ h4 (s + 3 × w) → d2;
//! - fusion at H/2: upsample(·) ‖ h2 (s) → d1;
//! - then ConvBlock d1 → d0, nearest 2× upsampling, ConvBlock d0 → d0 at H, and the sigmoid
//!   disparity head (3×3 reflect-padded conv d0 → 1).
//!
//! A fusion module: nearest 2× upsampling of the coarse input, concatenation, channel attention
//! (squeeze-and-excitation, r = 16), 3×3 convolution (zero padding, bias), ReLU.

use super::attention::ChannelGate;
use super::conv::Conv;
use super::decoder::{Conv3x3, ConvBlock};
use super::hrnet::{HrFeatures, HrnetEncoder};
use crate::config::HrnetConfig;
use tch::{Tensor, nn};

/// Feature fusion with channel attention.
#[derive(Debug)]
pub struct Fusion {
    gate: ChannelGate,
    conv: Conv,
}

impl Fusion {
    /// `high` channels of the coarse input, `low` channels of the concatenated finer features,
    /// `out` channels.
    pub fn new(p: &nn::Path, high: i64, low: i64, out: i64, bf16: bool) -> Self {
        Fusion {
            gate: ChannelGate::new(&(p / "attention"), high + low, false),
            conv: Conv::new(p / "conv", high + low, out, 3, 1, 1, true, bf16),
        }
    }

    /// Coarse N×high×h×w and finer N×·×2h×2w features → N×out×2h×2w.
    pub fn forward(&self, high: &Tensor, lows: &[Tensor]) -> Tensor {
        let s = high.size();
        let mut parts = vec![high.upsample_nearest2d([s[2] * 2, s[3] * 2], None, None)];
        parts.extend(lows.iter().map(|t| t.shallow_clone()));
        self.conv.forward(&self.gate.forward(&Tensor::cat(&parts, 1))).relu()
    }
}

/// The decoder's outputs at each resolution (for tests and inspection).
pub struct DecoderStages {
    /// d4 @ H/16, d3 @ H/8, d2 @ H/4, d1 @ H/2, d0 @ H.
    pub features: Vec<Tensor>,
    /// Sigmoid disparity N×1×H×W.
    pub sigmoid: Tensor,
}

/// DiffNet's depth network: HRNet encoder + fusion decoder + sigmoid head.
#[derive(Debug)]
pub struct DiffNet {
    encoder: HrnetEncoder,
    fusions: Vec<Fusion>,
    up0: ConvBlock,
    up1: ConvBlock,
    head: Conv3x3,
    _unused_heads: Vec<Conv3x3>,
}

impl DiffNet {
    /// The disparity head's bias (one value).
    pub fn head_bias(&self) -> Option<Tensor> {
        self.head.bias()
    }

    /// Builds DiffNet under `p` (`encoder.*`, `decoder.*`) for `in_channels` inputs, with
    /// decoder channels `dec` (5) and, with `unused_heads`, the never-used scale 1–3 heads of
    /// the authors' decoder (parameter parity only).
    pub fn new(p: &nn::Path, in_channels: i64, hr: &HrnetConfig, dec: &[i64], unused_heads: bool, bf16: bool) -> Self {
        let encoder = HrnetEncoder::new(&(p / "encoder"), in_channels, hr, bf16);
        let (w, s) = (hr.width, hr.stem);
        let d = p / "decoder";
        let fusions = vec![
            Fusion::new(&(&d / "fuse16"), 8 * w, 2 * 4 * w, dec[4], bf16),
            Fusion::new(&(&d / "fuse8"), dec[4], 3 * 2 * w, dec[3], bf16),
            Fusion::new(&(&d / "fuse4"), dec[3], s + 3 * w, dec[2], bf16),
            Fusion::new(&(&d / "fuse2"), dec[2], s, dec[1], bf16),
        ];
        let unused = if unused_heads {
            (1..4).map(|k| Conv3x3::new(&(&d / format!("dispconv_{k}")), dec[k], 1, bf16)).collect()
        } else {
            Vec::new()
        };
        DiffNet {
            encoder,
            fusions,
            up0: ConvBlock::new(&(&d / "up_0"), dec[1], dec[0], bf16),
            up1: ConvBlock::new(&(&d / "up_1"), dec[0], dec[0], bf16),
            head: Conv3x3::new(&(&d / "dispconv_0"), dec[0], 1, bf16),
            _unused_heads: unused,
        }
    }

    /// The encoder features of normalised N×C×H×W input.
    pub fn encode(&self, x: &Tensor, train: bool) -> HrFeatures {
        self.encoder.forward_t(x, train)
    }

    /// Every decoder stage and the sigmoid output for normalised N×C×H×W input (H, W multiples
    /// of 32).
    pub fn stages(&self, x: &Tensor, train: bool) -> DecoderStages {
        let f = self.encode(x, train);
        let lows = [f.h16, f.h8, f.h4, vec![f.h2]];
        let mut h = f.h32;
        let mut features = Vec::new();
        for (fu, low) in self.fusions.iter().zip(&lows) {
            h = fu.forward(&h, low);
            features.push(h.shallow_clone());
        }
        let y = self.up0.forward(&h);
        let s = y.size();
        let y = self.up1.forward(&y.upsample_nearest2d([s[2] * 2, s[3] * 2], None, None));
        features.push(y.shallow_clone());
        DecoderStages { sigmoid: self.head.forward(&y).sigmoid(), features }
    }

    /// Sigmoid output N×1×H×W in (0, 1) (bf16 in bf16 mode; the caller casts).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.stages(x, train).sigmoid
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::model::parameter_count;
    use tch::{Device, Kind};

    /// HRNet-W18 through stage 4 (no classification head), summed layer by layer by hand
    /// (conv weights k²·i·o, BN 2·o):
    /// stem 1,728 + 128 + 36,864 + 128 = 38,848; stage 1 (4 bottlenecks, 64 planes) 286,208;
    /// transition 1 (256→18, 256→36 s2) 124,524; stage 2 (1 module: branches 117,504 + fuse
    /// 6,588) 124,092; transition 2 (36→72 s2) 23,472; stage 3 (4 × (491,904 + 48,816))
    /// 2,162,880; transition 3 (72→144 s2) 93,600; stage 4 (3 × (1,987,200 + 249,012))
    /// 6,708,636. Total 9,562,260.
    const HRNET18: i64 = 9_562_260;

    /// DiffNet's decoder at the paper's channels (16, 32, 64, 128, 256), by hand: fusion 16
    /// (288 → 256: 663,808 + SE 2·288·18), fusion 8 (364 → 128: 419,456 + 2·364·22), fusion 4
    /// (246 → 64: 141,760 + 2·246·15), fusion 2 (128 → 32: 36,896 + 2·128·8), ConvBlocks 32→16
    /// (4,624) and 16→16 (2,320), heads at scales 0–3 (145 + 289 + 577 + 1,153).
    const DECODER: i64 = 663_808 + 10_368 + 419_456 + 16_016 + 141_760 + 7_380 + 36_896 + 2_048 + 4_624 + 2_320 + 145 + 289 + 577 + 1_153;

    #[test]
    fn paper_diffnet_has_the_hand_counted_parameters() {
        let m = Config::paper().model;
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = HrnetEncoder::new(&vs.root(), 3, &m.hrnet, false);
        assert_eq!(parameter_count(&vs), HRNET18);
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = DiffNet::new(&vs.root(), 3, &m.hrnet, &m.decoder_channels, true, false);
        let n = parameter_count(&vs);
        assert_eq!(n, HRNET18 + DECODER);
        // 10.87 M in all (the DiffNet paper's own table could not be consulted here to cross-check).
        assert_eq!((n as f64 / 1e4).round() / 100.0, 10.87);
        // The stereo stem takes 6 channels: 3·64·9 more weights.
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = DiffNet::new(&vs.root(), 6, &m.hrnet, &m.decoder_channels, true, false);
        assert_eq!(parameter_count(&vs), HRNET18 + DECODER + 1_728);
    }

    #[test]
    fn every_stage_has_the_published_shape() {
        let m = Config::paper().model;
        let vs = nn::VarStore::new(Device::Cpu);
        let net = DiffNet::new(&vs.root(), 3, &m.hrnet, &m.decoder_channels, false, false);
        let (h, w) = (64, 96);
        let x = Tensor::randn([1, 3, h, w], (Kind::Float, Device::Cpu));
        let f = net.encode(&x, false);
        assert_eq!(f.h2.size(), [1, 64, h / 2, w / 2]);
        let sizes = |v: &[Tensor]| v.iter().map(|t| t.size()).collect::<Vec<_>>();
        assert_eq!(
            sizes(&f.h4),
            vec![vec![1, 64, h / 4, w / 4], vec![1, 18, h / 4, w / 4], vec![1, 18, h / 4, w / 4], vec![1, 18, h / 4, w / 4]]
        );
        assert_eq!(sizes(&f.h8), vec![vec![1, 36, h / 8, w / 8]; 3]);
        assert_eq!(sizes(&f.h16), vec![vec![1, 72, h / 16, w / 16]; 2]);
        assert_eq!(f.h32.size(), [1, 144, h / 32, w / 32]);
        let s = net.stages(&x, false);
        let want = [(256, 16), (128, 8), (64, 4), (32, 2), (16, 1)];
        for (t, (c, d)) in s.features.iter().zip(want) {
            assert_eq!(t.size(), [1, c, h / d, w / d]);
        }
        assert_eq!(s.sigmoid.size(), [1, 1, h, w]);
        let (lo, hi) = (s.sigmoid.min().double_value(&[]), s.sigmoid.max().double_value(&[]));
        assert!(lo > 0.0 && hi < 1.0);
    }

    #[test]
    fn tiny_diffnet_trains_end_to_end_in_both_precisions() {
        // Gradients reach the first stem convolution, the deepest branch and the attention
        // MLPs, in fp32 and bf16, and the network is selected by `model.network`.
        for precision in ["fp32", "bf16-forced"] {
            let mut c = Config::tiny();
            c.set("model.network=diffnet").unwrap();
            c.set(&format!("model.precision={precision}")).unwrap();
            let vs = nn::VarStore::new(Device::Cpu);
            let net =
                crate::model::DispNet::new(&vs.root(), &c.model, crate::model::resolved_bf16(&c, Device::Cpu).unwrap(), 6, false).unwrap();
            assert!(matches!(net.body, crate::model::DispBody::Diff(_)));
            let x = Tensor::randn([2, 6, 64, 96], (Kind::Float, Device::Cpu));
            let y = net.forward_t(&x, true);
            assert_eq!(y.size(), [2, 1, 64, 96]);
            assert_eq!(y.kind(), Kind::Float);
            y.mean(Kind::Float).backward();
            let vars = vs.variables();
            for name in ["encoder.conv1.0.weight", "encoder.stage4.0.branches.3.0.conv1.weight", "decoder.fuse16.attention.fc1.weight"] {
                let g = vars.get(name).unwrap_or_else(|| panic!("no {name}")).grad();
                assert!(g.defined() && g.abs().sum(Kind::Float).double_value(&[]) > 0.0, "{precision}: no gradient at {name}");
            }
        }
    }
}
