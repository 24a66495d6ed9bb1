//! Frames to network tensors: u8 RGB H×W×3 → float N×3×H×W normalised `(x/255 − 0.45)/0.225`.

use super::sample::Frame;
use crate::error::{Error, Result};
use tch::{Device, Kind, Tensor};

/// Mean of the input normalisation.
pub const MEAN: f64 = 0.45;
/// Standard deviation of the input normalisation.
pub const STD: f64 = 0.225;

/// One frame → 3×H×W float tensor, normalised, on `device`.
pub fn frame_tensor(f: &Frame, device: Device) -> Tensor {
    Tensor::from_slice(&f.data)
        .view([f.height as i64, f.width as i64, 3])
        .permute([2, 0, 1])
        .to_device(device)
        .to_kind(Kind::Float)
        .g_div_scalar(255.0)
        .g_sub_scalar(MEAN)
        .g_div_scalar(STD)
}

/// Frames of equal size → N×3×H×W normalised batch.
pub fn batch(frames: &[&Frame], device: Device) -> Result<Tensor> {
    let Some(first) = frames.first() else {
        return Err(Error::Shape { context: "data::tensor::batch", message: "empty batch".into() });
    };
    for f in frames {
        if f.width != first.width || f.height != first.height {
            return Err(Error::Shape {
                context: "data::tensor::batch",
                message: format!("frames of {}x{} and {}x{} in one batch", first.width, first.height, f.width, f.height),
            });
        }
    }
    let ts: Vec<Tensor> = frames.iter().map(|f| frame_tensor(f, device)).collect();
    Ok(Tensor::stack(&ts, 0))
}

/// Inverse of the normalisation for a 3×H×W tensor → u8 frame (clamped).
pub fn tensor_frame(t: &Tensor) -> Result<Frame> {
    let s = t.size();
    if s.len() != 3 || s[0] != 3 {
        return Err(Error::Shape { context: "data::tensor::tensor_frame", message: format!("expected 3×H×W, got {s:?}") });
    }
    let u =
        ((t.to_device(Device::Cpu) * STD + MEAN) * 255.0).round().clamp(0.0, 255.0).to_kind(Kind::Uint8).permute([1, 2, 0]).contiguous();
    let data = Vec::<u8>::try_from(u.flatten(0, -1))?;
    Ok(Frame { width: s[2] as u32, height: s[1] as u32, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_round_trips_and_has_the_right_values() {
        let mut f = Frame::new(2, 1);
        f.data = vec![0, 255, 114, 10, 20, 30];
        let t = frame_tensor(&f, Device::Cpu);
        assert_eq!(t.size(), vec![3, 1, 2]);
        // Pixel (0,0) red = 0 → -0.45/0.225 = -2.
        assert!((t.double_value(&[0, 0, 0]) + 2.0).abs() < 1e-6);
        // Pixel (0,0) green = 255 → (1 - 0.45)/0.225.
        assert!((t.double_value(&[1, 0, 0]) - 0.55 / 0.225).abs() < 1e-5);
        // Pixel (1,0) red = 10.
        assert!((t.double_value(&[0, 0, 1]) - (10.0 / 255.0 - 0.45) / 0.225).abs() < 1e-5);
        assert_eq!(tensor_frame(&t).unwrap(), f);
    }
}
