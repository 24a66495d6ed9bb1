//! The stereo learner: the disparity generator with its VarStore, the stereo objective, and
//! depth prediction for evaluation.

use crate::config::{Config, LossConfig};
use crate::data::sample::{DepthMap, StereoSample};
use crate::data::tensor;
use crate::error::{Error, Result};
use crate::loss::stereo::{StereoLoss, stereo_loss};
use crate::model::{DispNet, stereo_disparity};
use std::path::Path;
use tch::{Device, Kind, Tensor, nn};

/// Disparity network + its parameters for stereo (6-channel input left‖right).
pub struct StereoLearner {
    /// Parameters.
    pub vs: nn::VarStore,
    /// The network.
    pub net: DispNet,
    /// Maximum disparity (width fraction).
    pub max_disp: f64,
    /// Loss weights.
    pub loss_cfg: LossConfig,
    /// Device.
    pub device: Device,
}

impl StereoLearner {
    /// Builds the network on `device` (weights from libtorch's seeded generator; ImageNet
    /// weights when `model.imagenet_weights` names a file).
    pub fn new(cfg: &Config, device: Device) -> Result<Self> {
        let vs = nn::VarStore::new(device);
        let net = DispNet::new(&vs.root(), &cfg.model, 6)?;
        let mut l = StereoLearner {
            vs,
            net,
            max_disp: cfg.model.stereo_max_disp,
            loss_cfg: cfg.loss.clone(),
            device,
        };
        if !cfg.model.imagenet_weights.is_empty() {
            load_imagenet(&mut l.vs, Path::new(&cfg.model.imagenet_weights))?;
        }
        Ok(l)
    }

    /// Disparity (width fraction) on the right view's grid, N×1×H×W, from normalised
    /// N×3×H×W `left` and `right`.
    pub fn disparity(&self, left: &Tensor, right: &Tensor, train: bool) -> Tensor {
        let x = Tensor::cat(&[left, right], 1);
        stereo_disparity(&self.net.forward_t(&x, train), self.max_disp)
    }

    /// Disparity on the **left** view's grid: mirror both images and swap them (the mirrored
    /// right image acts as a left view), predict, mirror back. N×1×H×W, width fraction.
    pub fn disparity_left(&self, left: &Tensor, right: &Tensor, train: bool) -> Tensor {
        self.disparity(&right.flip([3]), &left.flip([3]), train)
            .flip([3])
    }

    /// The stereo loss on a batch (training mode).
    pub fn loss(&self, left: &Tensor, right: &Tensor) -> StereoLoss {
        let disp = self.disparity(left, right, true);
        stereo_loss(left, right, &disp, &self.loss_cfg)
    }

    /// Metric depth (metres) of the right camera, `fx·B / (disp·W)`, at the sample's resolution.
    /// With `left_grid`, the left camera's depth through [`Self::disparity_left`].
    pub fn predict_depth(&self, s: &StereoSample, left_grid: bool) -> Result<DepthMap> {
        let l = tensor::batch(&[&s.left], self.device)?;
        let r = tensor::batch(&[&s.right], self.device)?;
        let disp = tch::no_grad(|| {
            if left_grid {
                self.disparity_left(&l, &r, false)
            } else {
                self.disparity(&l, &r, false)
            }
        });
        disparity_to_depth(&disp, s.k.fx, s.baseline, s.left.width, s.left.height)
    }
}

/// Converts a 1×1×h×w width-fraction disparity to metric depth at `width` × `height`:
/// disparity resized bilinearly, then `depth = fx·B / (disp·W)` (fx in pixels at `width`).
pub fn disparity_to_depth(
    disp: &Tensor,
    fx: f64,
    baseline: f64,
    width: u32,
    height: u32,
) -> Result<DepthMap> {
    let s = disp.size();
    if s.len() != 4 || s[0] != 1 || s[1] != 1 {
        return Err(Error::Shape {
            context: "disparity_to_depth",
            message: format!("expected 1×1×H×W, got {s:?}"),
        });
    }
    let d = if s[2] != height as i64 || s[3] != width as i64 {
        disp.upsample_bilinear2d([height as i64, width as i64], false, None, None)
    } else {
        disp.shallow_clone()
    };
    let depth = (d * width as f64).clamp_min(1e-6).reciprocal() * (fx * baseline);
    let data = Vec::<f32>::try_from(
        depth
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .flatten(0, -1),
    )?;
    Ok(DepthMap {
        width,
        height,
        data,
    })
}

/// Copies ImageNet ResNet18 weights (torchvision names: `conv1.weight`, `bn1.*`, `layerN.B.*`)
/// from a `.safetensors` file into the encoder. A 6-channel first convolution gets the RGB kernel
/// repeated twice along the input channels and halved.
pub fn load_imagenet(vs: &mut nn::VarStore, path: &Path) -> Result<()> {
    let tensors = Tensor::read_safetensors(path).map_err(|e| Error::Data {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let vars = vs.variables();
    let mut copied = 0;
    for (name, t) in tensors {
        let key = format!("encoder.{name}");
        let Some(dst) = vars.get(&key) else { continue };
        let mut src = t.to_kind(dst.kind()).to_device(dst.device());
        if name == "conv1.weight" && dst.size()[1] == 2 * src.size()[1] {
            src = Tensor::cat(&[&src, &src], 1) / 2.0;
        }
        if src.size() != dst.size() {
            return Err(Error::data(
                path,
                format!(
                    "'{name}' has shape {:?}, the encoder expects {:?}",
                    src.size(),
                    dst.size()
                ),
            ));
        }
        let mut d = dst.shallow_clone();
        tch::no_grad(|| d.copy_(&src));
        copied += 1;
    }
    if copied == 0 {
        return Err(Error::data(
            path,
            "no torchvision ResNet tensor names matched the encoder",
        ));
    }
    tracing::info!("loaded {copied} ImageNet tensors from {}", path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imagenet_weights_load_with_the_6_channel_rule() {
        let cfg = Config::tiny();
        let l = StereoLearner::new(&cfg, Device::Cpu).unwrap();
        let c0 = cfg.model.encoder_channels[0];
        let rgb = Tensor::randn([c0, 3, 7, 7], (Kind::Float, Device::Cpu));
        let gamma = Tensor::rand([c0], (Kind::Float, Device::Cpu));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r18.safetensors");
        Tensor::write_safetensors(
            &[
                ("conv1.weight", &rgb),
                ("bn1.weight", &gamma),
                ("fc.weight", &gamma),
            ],
            &p,
        )
        .unwrap();
        let mut vs = l.vs;
        load_imagenet(&mut vs, &p).unwrap();
        let v = vs.variables();
        let w = &v["encoder.conv1.weight"];
        assert_eq!(w.size(), vec![c0, 6, 7, 7]);
        // Both halves are the RGB kernel divided by two.
        assert!(
            (w.narrow(1, 0, 3) - &rgb / 2.0)
                .abs()
                .max()
                .double_value(&[])
                < 1e-7
        );
        assert!(
            (w.narrow(1, 3, 3) - &rgb / 2.0)
                .abs()
                .max()
                .double_value(&[])
                < 1e-7
        );
        assert!(v["encoder.bn1.weight"].equal(&gamma));
        // A file with no matching names is an error naming it.
        let q = dir.path().join("other.safetensors");
        Tensor::write_safetensors(&[("head.weight", &gamma)], &q).unwrap();
        assert!(
            load_imagenet(&mut vs, &q)
                .unwrap_err()
                .to_string()
                .contains("other.safetensors")
        );
    }
}
