//! Attention gates of DiffNet's networks:
//! - the **channel gate** (squeeze-and-excitation, Hu et al. 2018; with max pooling as well in
//!   CBAM, Woo et al. 2018): `x · σ(MLP(avgpool x) [+ MLP(maxpool x)])`, the MLP being
//!   `C → C/r → C` with ReLU between, no biases, r = 16;
//! - the **spatial gate** (CBAM): `x · σ(conv7×7([mean_c x; max_c x]))`, one 2 → 1 convolution
//!   without bias.
//!
//! Both gates keep the input's shape N×C×H×W and dtype (fp32, or bf16 between bf16
//! convolutions); the gate values are computed in fp32.

use super::conv::Conv;
use tch::{Kind, Tensor, nn};

/// Reduction ratio r of the channel gate's MLP.
pub const REDUCTION: i64 = 16;

/// Channel attention: a per-channel weight in (0, 1) from globally pooled features.
#[derive(Debug)]
pub struct ChannelGate {
    fc1: nn::Linear,
    fc2: nn::Linear,
    with_max: bool,
}

impl ChannelGate {
    /// A gate for `c` channels under `p` (`fc1`, `fc2`); hidden width max(c / 16, 1).
    /// `with_max` adds the max-pooled branch (CBAM); without it this is squeeze-and-excitation.
    pub fn new(p: &nn::Path, c: i64, with_max: bool) -> Self {
        let hidden = (c / REDUCTION).max(1);
        let cfg = nn::LinearConfig { bias: false, ..Default::default() };
        ChannelGate { fc1: nn::linear(p / "fc1", c, hidden, cfg), fc2: nn::linear(p / "fc2", hidden, c, cfg), with_max }
    }

    fn mlp(&self, v: &Tensor) -> Tensor {
        v.apply(&self.fc1).relu().apply(&self.fc2)
    }

    /// N×C×H×W → N×C×H×W, each channel scaled by its gate value.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let avg = x.mean_dim(&[2i64, 3][..], false, Kind::Float);
        let mut logits = self.mlp(&avg);
        if self.with_max {
            logits = logits + self.mlp(&x.amax([2i64, 3], false).to_kind(Kind::Float));
        }
        let s = x.size();
        x * logits.sigmoid().to_kind(x.kind()).view([s[0], s[1], 1, 1])
    }
}

/// Spatial attention: a per-pixel weight in (0, 1) from the channel mean and maximum.
#[derive(Debug)]
pub struct SpatialGate {
    conv: Conv,
}

impl SpatialGate {
    /// The 7×7 gate under `p` (`conv.weight`, 2·49 parameters).
    pub fn new(p: &nn::Path, bf16: bool) -> Self {
        SpatialGate { conv: Conv::new(p / "conv", 2, 1, 7, 1, 3, false, bf16) }
    }

    /// N×C×H×W → N×C×H×W, each pixel scaled by its gate value.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mean = x.mean_dim(&[1i64][..], true, x.kind());
        let max = x.amax([1i64], true);
        let g = self.conv.forward(&Tensor::cat(&[mean, max], 1)).to_kind(Kind::Float).sigmoid();
        x * g.to_kind(x.kind())
    }
}

/// CBAM: the channel gate (average and max pooling) followed by the spatial gate.
#[derive(Debug)]
pub struct Cbam {
    channel: ChannelGate,
    spatial: SpatialGate,
}

impl Cbam {
    /// CBAM for `c` channels under `p` (`channel.*`, `spatial.*`): 2·c·max(c/16, 1) + 98
    /// parameters.
    pub fn new(p: &nn::Path, c: i64, bf16: bool) -> Self {
        Cbam { channel: ChannelGate::new(&(p / "channel"), c, true), spatial: SpatialGate::new(&(p / "spatial"), bf16) }
    }

    /// N×C×H×W → N×C×H×W.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.spatial.forward(&self.channel.forward(x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn set(t: &Tensor, v: &[f32]) {
        tch::no_grad(|| t.shallow_clone().copy_(&Tensor::from_slice(v).view(t.size().as_slice())));
    }

    #[test]
    fn channel_gate_by_hand() {
        // c = 16 → hidden 1. fc1 = all 1/16 (the mean of the pooled vector), fc2 = 1 for
        // channel 0, −1 for the others. A channel whose mean is m: pooled avg m_c, hidden
        // relu(mean_c m_c), logit ±hidden.
        let vs = nn::VarStore::new(Device::Cpu);
        let g = ChannelGate::new(&vs.root(), 16, false);
        set(&g.fc1.ws, &[1.0 / 16.0; 16]);
        let mut w2 = vec![-1.0f32; 16];
        w2[0] = 1.0;
        set(&g.fc2.ws, &w2);
        // Channel c is constant 2: the pooled mean over channels is 2, hidden = 2.
        let x = Tensor::full([1, 16, 3, 4], 2.0, (Kind::Float, Device::Cpu));
        let y = g.forward(&x);
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        assert!((y.double_value(&[0, 0, 1, 1]) - 2.0 * sig(2.0)).abs() < 1e-6);
        assert!((y.double_value(&[0, 5, 2, 3]) - 2.0 * sig(-2.0)).abs() < 1e-6);
        // With the max branch the logit doubles (avg = max for a constant input).
        let vs2 = nn::VarStore::new(Device::Cpu);
        let g2 = ChannelGate::new(&vs2.root(), 16, true);
        set(&g2.fc1.ws, &[1.0 / 16.0; 16]);
        set(&g2.fc2.ws, &w2);
        assert!((g2.forward(&x).double_value(&[0, 0, 0, 0]) - 2.0 * sig(4.0)).abs() < 1e-6);
    }

    #[test]
    fn spatial_gate_by_hand() {
        // A kernel that is 1 at the centre tap of the mean channel only: the gate of a pixel is
        // σ(mean over channels at that pixel).
        let vs = nn::VarStore::new(Device::Cpu);
        let g = SpatialGate::new(&vs.root(), false);
        let mut w = vec![0.0f32; 98];
        w[24] = 1.0;
        set(&g.conv.conv.ws, &w);
        let x = Tensor::from_slice(&[1.0f32, 3.0, -2.0, 0.0]).view([1, 2, 1, 2]);
        let y = g.forward(&x);
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        // Pixel 0: channels (1, −2) → mean −0.5; pixel 1: (3, 0) → 1.5.
        assert!((y.double_value(&[0, 0, 0, 0]) - sig(-0.5)).abs() < 1e-6);
        assert!((y.double_value(&[0, 1, 0, 0]) - (-2.0 * sig(-0.5))).abs() < 1e-6);
        assert!((y.double_value(&[0, 0, 0, 1]) - 3.0 * sig(1.5)).abs() < 1e-6);
    }

    #[test]
    fn cbam_parameter_count_closed_form() {
        for c in [16i64, 64, 512] {
            let vs = nn::VarStore::new(Device::Cpu);
            let _ = Cbam::new(&vs.root(), c, false);
            assert_eq!(crate::model::parameter_count(&vs), 2 * c * (c / 16).max(1) + 98);
        }
    }
}
