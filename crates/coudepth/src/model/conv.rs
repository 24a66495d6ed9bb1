//! A 2-D convolution that can run in bfloat16 with fp32 master weights (`model.precision =
//! "bf16"`), as libtorch's autocast does for convolutions (tch exposes only the CUDA autocast
//! switch): the weights are cast to bf16 for the convolution, an fp32 input is cast to bf16, and
//! the output stays bf16, so the activations between convolutions (batch norm with fp32
//! parameters, ReLU/ELU, residual adds, upsampling) run in bf16 too. The networks cast their
//! outputs back to fp32; warps, losses, gradients of the master weights and Adam stay fp32. On
//! CPUs with AMX or AVX512-BF16 and on GPUs, oneDNN / cuDNN run these convolutions several times
//! faster.

use tch::{Kind, Tensor, nn};

/// The same tensor in NHWC ("channels-last") strides, which oneDNN's bf16 kernels prefer; the
/// layout propagates through the following convolutions.
fn channels_last(x: &Tensor) -> Tensor {
    if x.dim() != 4 {
        return x.shallow_clone();
    }
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Convolution with its stride and padding, in fp32 or bf16.
#[derive(Debug)]
pub struct Conv {
    /// The parameters (`weight`, optional `bias` under the module's path).
    pub conv: nn::Conv2D,
    stride: i64,
    padding: i64,
    bf16: bool,
}

impl Conv {
    /// A k×k convolution `i → o` channels under path `p`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(p: nn::Path, i: i64, o: i64, k: i64, stride: i64, padding: i64, bias: bool, bf16: bool) -> Self {
        let conv = nn::conv2d(p, i, o, k, nn::ConvConfig { stride, padding, bias, ..Default::default() });
        Conv { conv, stride, padding, bf16 }
    }

    /// N×i×H×W → N×o×H'×W' (fp32 → fp32; in bf16 mode any input → bf16).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        if !self.bf16 {
            return x.apply(&self.conv);
        }
        let w = self.conv.ws.to_kind(Kind::BFloat16);
        let b = self.conv.bs.as_ref().map(|b| b.to_kind(Kind::BFloat16));
        let x = if x.kind() == Kind::BFloat16 { x.shallow_clone() } else { channels_last(&x.to_kind(Kind::BFloat16)) };
        let w = channels_last(&w);
        x.conv2d(&w, b, [self.stride, self.stride], [self.padding, self.padding], [1, 1], 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn bf16_convolution_is_the_fp32_one_to_bf16_precision_with_fp32_gradients() {
        tch::manual_seed(1);
        let vs = nn::VarStore::new(Device::Cpu);
        let a = Conv::new(vs.root() / "c", 8, 16, 3, 2, 1, true, false);
        let vs2 = nn::VarStore::new(Device::Cpu);
        let b = Conv::new(vs2.root() / "c", 8, 16, 3, 2, 1, true, true);
        tch::no_grad(|| {
            b.conv.ws.shallow_clone().copy_(&a.conv.ws);
            if let (Some(x), Some(y)) = (&b.conv.bs, &a.conv.bs) {
                x.shallow_clone().copy_(y);
            }
        });
        let x = Tensor::randn([2, 8, 12, 10], (Kind::Float, Device::Cpu));
        let (ya, yb) = (a.forward(&x), b.forward(&x).to_kind(Kind::Float));
        assert_eq!(ya.size(), vec![2, 16, 6, 5]);
        // bf16 keeps 8 mantissa bits: relative error of a 72-term dot product ≈ 1 %.
        let rel = (&ya - &yb).norm().double_value(&[]) / ya.norm().double_value(&[]);
        assert!(rel < 0.02, "{rel}");
        ya.sum(Kind::Float).backward();
        yb.sum(Kind::Float).backward();
        let (ga, gb) = (a.conv.ws.grad(), b.conv.ws.grad());
        assert_eq!(gb.kind(), Kind::Float);
        let cos = (&ga * &gb).sum(Kind::Float).double_value(&[]) / (ga.norm().double_value(&[]) * gb.norm().double_value(&[]));
        assert!(cos > 0.999, "{cos}");
    }
}
