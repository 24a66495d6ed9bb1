//! Networks: the ResNet18 encoder, the monodepth2-style disparity decoder, and the disparity
//! generator that joins them (METHOD.md §1.1).

pub mod decoder;
pub mod resnet;

use crate::config::ModelConfig;
use crate::error::{Error, Result};
use tch::{Tensor, nn};

/// The disparity generator: encoder + decoder + sigmoid head.
#[derive(Debug)]
pub struct DispNet {
    encoder: resnet::ResNetEncoder,
    decoder: decoder::DispDecoder,
}

impl DispNet {
    /// Builds the network under `path` for `in_channels` inputs (3 for SfM, 6 for stereo).
    pub fn new(path: &nn::Path, cfg: &ModelConfig, in_channels: i64) -> Result<Self> {
        if cfg.network != "resnet18" {
            return Err(Error::config("model.network", format!("'{}' is not available (known: resnet18)", cfg.network)));
        }
        let encoder = resnet::ResNetEncoder::new(&(path / "encoder"), in_channels, &cfg.encoder_channels, &cfg.encoder_blocks);
        let decoder = decoder::DispDecoder::new(&(path / "decoder"), &cfg.encoder_channels, &cfg.decoder_channels, cfg.unused_heads);
        Ok(DispNet { encoder, decoder })
    }

    /// Sigmoid output at full resolution, N×1×H×W in (0, 1), for normalised input
    /// N×C×H×W (H, W multiples of 32). `train` selects batch-norm's training mode.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let f = self.encoder.forward_t(x, train);
        self.decoder.forward(&f)
    }

    /// The encoder.
    pub fn encoder(&self) -> &resnet::ResNetEncoder {
        &self.encoder
    }
}

/// Stereo disparity as a fraction of the image width: `max_disp · sigmoid` (paper: 0.3).
pub fn stereo_disparity(sigmoid: &Tensor, max_disp: f64) -> Tensor {
    sigmoid * max_disp
}

/// SfM disparity `10·sigmoid + 0.01` (scale-ambiguous inverse depth); depth = 1 / disparity.
pub fn sfm_disparity(sigmoid: &Tensor) -> Tensor {
    sigmoid * 10.0 + 0.01
}

/// Number of scalar parameters in trainable variables of `vs` (BN γ/β included, running
/// statistics excluded).
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
}
