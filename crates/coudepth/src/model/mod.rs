//! Networks: the ResNet18 encoder, the monodepth2-style disparity decoder, and the disparity
//! generator that joins them (METHOD.md §1.1); DiffNet, the paper's comparison network (HRNet
//! encoder, fusion decoder with channel attention; METHOD.md §1.3); the pose network.

pub mod attention;
pub mod conv;
pub mod correlation;
pub mod decoder;
pub mod diffnet;
pub mod hrnet;
pub mod pose;
pub mod resnet;

use crate::config::{ModelConfig, Network};
use crate::error::Result;
use tch::{Tensor, nn};

pub use crate::config::MIN_INPUT_SIDE;

/// The disparity generator (`model.network`): an optional correlation volume in front
/// (`model.stereo_input = "correlation"`), then encoder + decoder + sigmoid head.
#[derive(Debug)]
pub struct DispNet {
    /// The stereo correlation volume, when the network has one (its parameters under `matcher`).
    pub matcher: Option<correlation::CostVolume>,
    /// Encoder and decoder.
    pub body: DispBody,
}

/// Encoder and decoder of the disparity generator (`model.network`).
#[derive(Debug)]
pub enum DispBody {
    /// The proposed network: ResNet encoder + monodepth2-style decoder.
    ResNet {
        /// Encoder.
        encoder: resnet::ResNetEncoder,
        /// Decoder.
        decoder: decoder::DispDecoder,
    },
    /// DiffNet.
    Diff(diffnet::DiffNet),
}

impl DispNet {
    /// Builds the network under `path` for `in_channels` inputs (3 for SfM, 6 for stereo), its
    /// convolutions in bf16 when `bf16` (the resolved `model.precision`, [`resolved_bf16`]), with
    /// the scale 1–3 heads when `multi_scale` (`loss.multi_scale`; ResNet decoder only). A
    /// stereo network (6 input channels) with `model.stereo_input = "correlation"` gets a
    /// [`correlation::CostVolume`] up to `model.stereo_max_disp` in front of its encoder.
    pub fn new(path: &nn::Path, cfg: &ModelConfig, bf16: bool, in_channels: i64, multi_scale: bool) -> Result<Self> {
        let matcher = (cfg.stereo_input == crate::config::StereoInput::Correlation && in_channels == 6)
            .then(|| correlation::CostVolume::new(&(path / "matcher"), cfg.stereo_max_disp, bf16));
        let enc_in = if matcher.is_some() { correlation::CostVolume::out_channels() } else { in_channels };
        let body = match cfg.network {
            Network::Resnet18 => {
                let encoder =
                    resnet::ResNetEncoder::new(&(path / "encoder"), enc_in, &cfg.encoder_channels, &cfg.encoder_blocks, false, bf16);
                let decoder = decoder::DispDecoder::new(
                    &(path / "decoder"),
                    &cfg.encoder_channels,
                    &cfg.decoder_channels,
                    cfg.unused_heads || multi_scale,
                    bf16,
                );
                DispBody::ResNet { encoder, decoder }
            }
            Network::Diffnet => {
                DispBody::Diff(diffnet::DiffNet::new(path, enc_in, &cfg.hrnet, &cfg.decoder_channels, cfg.unused_heads, bf16))
            }
        };
        Ok(DispNet { matcher, body })
    }

    /// Sets the disparity head's bias so that the network starts at sigmoid output `p` (0 < p < 1)
    /// everywhere its last features are zero: bias = logit(p) (`model.stereo_init_disp`).
    pub fn init_output(&mut self, p: f64) -> Result<()> {
        if !(p > 0.0 && p < 1.0) {
            return Err(crate::error::Error::config(
                "model.stereo_init_disp",
                format!("must lie strictly between 0 and model.stereo_max_disp (sigmoid {p})"),
            ));
        }
        let bias = match &self.body {
            DispBody::ResNet { decoder, .. } => decoder.head_bias(),
            DispBody::Diff(d) => d.head_bias(),
        };
        let Some(mut b) = bias else {
            return Err(crate::error::Error::config("model.stereo_init_disp", "the disparity head has no bias"));
        };
        tch::no_grad(|| {
            let _ = b.fill_((p / (1.0 - p)).ln());
        });
        Ok(())
    }

    /// The encoder's input: `x` itself, or `x` with its correlation volume.
    fn input(&self, x: &Tensor) -> Tensor {
        match &self.matcher {
            Some(m) => m.forward(x),
            None => x.shallow_clone(),
        }
    }

    /// Sigmoid output at full resolution, N×1×H×W in (0, 1), for normalised input
    /// N×C×H×W (H, W multiples of 32). `train` selects batch-norm's training mode.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let x = self.input(x);
        let y = match &self.body {
            DispBody::ResNet { encoder, decoder } => decoder.forward(&encoder.forward_t(&x, train)),
            DispBody::Diff(d) => d.forward_t(&x, train),
        };
        // bf16 convolutions leave bf16 activations: the output is fp32 again.
        y.to_kind(tch::Kind::Float)
    }

    /// The sigmoids of scales 0..=3 (N×1×(H/2^s)×(W/2^s), fp32) for the multi-scale loss; the
    /// full-resolution one alone for DiffNet or a decoder built without side heads.
    pub fn forward_scales_t(&self, x: &Tensor, train: bool) -> Vec<Tensor> {
        let x = self.input(x);
        let ys = match &self.body {
            DispBody::ResNet { encoder, decoder } => decoder.forward_scales(&encoder.forward_t(&x, train)),
            DispBody::Diff(d) => vec![d.forward_t(&x, train)],
        };
        ys.into_iter().map(|y| y.to_kind(tch::Kind::Float)).collect()
    }
}

/// Whether `cfg`'s networks run their convolutions in bf16 on `device`: `model.precision`
/// resolved for the device, the CPU and the image size (`data.height × data.width`) by
/// [`crate::device::resolve_precision`]; an error for `bf16` on a CPU without native bf16.
pub fn resolved_bf16(cfg: &crate::Config, device: tch::Device) -> Result<bool> {
    let bf16 = crate::device::resolve_precision(
        cfg.model.precision,
        device,
        i64::from(cfg.data.height) * i64::from(cfg.data.width),
        crate::device::this_cpu(),
    )?;
    tracing::debug!(precision = %cfg.model.precision, bf16, "convolution precision resolved");
    Ok(bf16)
}

/// Whether the pose network has CBAM blocks: DiffNet's does (ResNet18 + CBAM).
pub fn pose_cbam(cfg: &ModelConfig) -> bool {
    cfg.network == Network::Diffnet
}

/// Stereo disparity as a fraction of the image width: `max_disp · sigmoid` (paper: 0.3).
pub fn stereo_disparity(sigmoid: &Tensor, max_disp: f64) -> Tensor {
    sigmoid * max_disp
}

/// SfM disparity `10·sigmoid + 0.01` (scale-ambiguous inverse depth); depth = 1 / disparity.
pub fn sfm_disparity(sigmoid: &Tensor) -> Tensor {
    sigmoid * 10.0 + 0.01
}

/// The trainable variables of `vs`, sorted by name (BN running statistics excluded).
pub fn trainable(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    by_name(vs, true)
}

/// The non-trainable variables of `vs` (BN running statistics), sorted by name.
pub fn buffers(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    by_name(vs, false)
}

/// The variables of `vs` that do (`trainable`) or do not require a gradient, sorted by name so
/// that every call lists them in one order (the var store's map has none).
fn by_name(vs: &nn::VarStore, trainable: bool) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad() == trainable).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Number of scalar parameters in trainable variables of `vs` (BN γ/β included, running
/// statistics excluded).
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use tch::{Device, Kind};

    #[test]
    fn paper_preset_matches_the_published_parameter_counts() {
        let cfg = Config::paper().model;
        // ResNet18 without fc: 11,176,512 (3-channel) and 11,185,920 (6-channel input).
        for (inc, want) in [(3, 11_176_512), (6, 11_185_920)] {
            let vs = nn::VarStore::new(Device::Cpu);
            let _enc = resnet::ResNetEncoder::new(&vs.root(), inc, &cfg.encoder_channels, &cfg.encoder_blocks, false, false);
            assert_eq!(parameter_count(&vs), want, "{inc}-channel encoder");
        }
        // The monodepth2 decoder with all four heads: 3,152,724.
        let vs = nn::VarStore::new(Device::Cpu);
        let _dec = decoder::DispDecoder::new(&vs.root(), &cfg.encoder_channels, &cfg.decoder_channels, true, false);
        assert_eq!(parameter_count(&vs), 3_152_724);
    }

    #[test]
    fn feature_taps_and_output_have_the_documented_shapes() {
        let cfg = Config::tiny().model;
        let vs = nn::VarStore::new(Device::Cpu);
        let net = DispNet::new(&vs.root(), &cfg, false, 6, false).unwrap();
        let x = Tensor::randn([2, 6, 64, 96], (Kind::Float, Device::Cpu));
        let DispBody::ResNet { encoder, .. } = &net.body else { panic!("resnet18 is the default") };
        let f = encoder.forward_t(&x, false);
        let c = &cfg.encoder_channels;
        let want = [(c[0], 32, 48), (c[1], 16, 24), (c[2], 8, 12), (c[3], 4, 6), (c[4], 2, 3)];
        for (t, (ch, h, w)) in f.iter().zip(want) {
            assert_eq!(t.size(), vec![2, ch, h, w]);
        }
        let y = net.forward_t(&x, true);
        assert_eq!(y.size(), vec![2, 1, 64, 96]);
        let (lo, hi) = (y.min().double_value(&[]), y.max().double_value(&[]));
        assert!(lo > 0.0 && hi < 1.0);
        let d = stereo_disparity(&y, 0.3);
        assert!(d.max().double_value(&[]) <= 0.3);
        let s = sfm_disparity(&y);
        assert!(s.min().double_value(&[]) >= 0.01 && s.max().double_value(&[]) <= 10.01);
        // An unknown network is refused where it is named: the config (the type has no other value).
        let e = crate::Config::tiny().set("model.network=vgg").unwrap_err().to_string();
        assert!(e.contains("model.network") && e.contains("resnet18"), "{e}");
    }
}
