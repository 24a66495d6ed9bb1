//! The pose and intrinsics generator (METHOD.md §1.2): a ResNet encoder on concat(a, b) and a
//! head giving 10 numbers — 6 for the pose (0.01 × (translation, Euler angles)) and 4 for the
//! camera (Gordon et al. 2019: fx = softplus·W, fy = softplus·H, cx = (o + 0.5)·W, cy = (o + 0.5)·H).

use super::resnet::ResNetEncoder;
use tch::{Kind, Tensor, nn};

/// Pose + intrinsics network.
#[derive(Debug)]
pub struct PoseNet {
    encoder: ResNetEncoder,
    c1: nn::Conv2D,
    c2: nn::Conv2D,
    c3: nn::Conv2D,
    c4: nn::Conv2D,
    /// Multiplier of the four raw intrinsics outputs (1 = METHOD.md §1.2).
    pub intrinsics_scale: f64,
    /// `model.intrinsics_model = "camera"`: the four raw intrinsics numbers (4, divided by
    /// [`CAMERA_K_GAIN`]) shared by every pair, in place of the head's last four outputs.
    camera: Option<Tensor>,
    /// `model.focal_init`: biases added to the raw fx, fy outputs inside the softplus
    /// (softplus⁻¹ of the prior's fx/W, fy/H); zero = Gordon et al.'s start at ln 2.
    focal_bias: [f64; 2],
    /// Factor on the three raw translation outputs (`model.pose_translation_scale`; METHOD.md
    /// §1.2: 0.01, as on the rotation).
    pub translation_scale: f64,
}

/// Gain of the shared camera intrinsics: raw = gain × parameter. Adam moves a parameter by
/// about the learning rate per step; the gain lets K cross its range (raw fy ≈ 1.8 for KITTI's
/// fy/H) in a few hundred steps at the tiny preset's 5e-4, as the head's many weights do.
pub const CAMERA_K_GAIN: f64 = 10.0;

/// The outputs for a batch of pairs.
pub struct PoseOutput {
    /// `b_from_a` as N×3×4 `[R | t]` (R = Rx·Ry·Rz of the Euler angles).
    pub b_from_a: Tensor,
    /// Intrinsics N×3×3 in pixels at the input resolution.
    pub k: Tensor,
    /// The 6 pose numbers after their scaling (translation × `translation_scale`, Euler angles
    /// × 0.01): N×6 (tx, ty, tz, a0, a1, a2).
    pub pose6: Tensor,
}

impl PoseNet {
    /// Encoder channels / blocks as the depth network's; `head` = width of the head (paper 256);
    /// `cbam`: CBAM attention in every encoder block (DiffNet's pose network).
    pub fn new(p: &nn::Path, channels: &[i64], blocks: &[usize], head: i64, cbam: bool, bf16: bool) -> Self {
        let encoder = ResNetEncoder::new(&(p / "encoder"), 6, channels, blocks, cbam, bf16);
        let c = |name: &str, i: i64, o: i64, k: i64| nn::conv2d(p / name, i, o, k, nn::ConvConfig { padding: k / 2, ..Default::default() });
        PoseNet {
            c1: c("squeeze", channels[4], head, 1),
            c2: c("pose_0", head, head, 3),
            c3: c("pose_1", head, head, 3),
            c4: c("pose_2", head, 10, 1),
            intrinsics_scale: 1.0,
            camera: None,
            focal_bias: [0.0, 0.0],
            translation_scale: 0.01,
            encoder,
        }
    }

    /// The same network with one learned K for the camera (`model.intrinsics_model = "camera"`):
    /// a variable `camera_k` (4) under `p`, zero at the start (fx = ln 2·W, fy = ln 2·H, the
    /// principal point at the image centre).
    pub fn with_camera_intrinsics(mut self, p: &nn::Path) -> Self {
        self.camera = Some(p.zeros("camera_k", &[4]));
        self
    }

    /// The same network with its learned focal lengths starting at `[fx/W, fy/H]`
    /// (`model.focal_init`, both positive): fx = softplus(o + softplus⁻¹(fx/W))·W, and fy alike,
    /// so a raw output of 0 gives the prior.
    pub fn with_focal_init(mut self, focal: [f64; 2]) -> Self {
        // softplus⁻¹(y) = ln(eʸ − 1) = y + ln(1 − e⁻ʸ), the second form stable for large y.
        let inv = |y: f64| y + (-(-y).exp()).ln_1p();
        self.focal_bias = [inv(focal[0]), inv(focal[1])];
        self
    }

    /// The 10 raw numbers for normalised frames `a`, `b` (N×3×H×W each): N×10.
    pub fn raw(&self, a: &Tensor, b: &Tensor, train: bool) -> Tensor {
        let f = self.encoder.forward_t(&Tensor::cat(&[a, b], 1), train);
        let x = f[4].to_kind(Kind::Float).apply(&self.c1).relu().apply(&self.c2).relu().apply(&self.c3).relu().apply(&self.c4);
        x.mean_dim(&[2i64, 3][..], false, Kind::Float)
    }

    /// Pose `b_from_a` (frame a's points into frame b) and intrinsics for the pair.
    pub fn forward_t(&self, a: &Tensor, b: &Tensor, train: bool) -> PoseOutput {
        let s = a.size();
        let (h, w) = (s[2] as f64, s[3] as f64);
        let out = self.raw(a, b, train);
        let pose6 = Tensor::cat(&[out.narrow(1, 0, 3) * self.translation_scale, out.narrow(1, 3, 3) * 0.01], 1);
        let b_from_a = pose_matrix(&pose6);
        let o = match &self.camera {
            Some(c) => (c * CAMERA_K_GAIN).to_kind(Kind::Float).unsqueeze(0).expand([s[0], 4], false),
            None => out.narrow(1, 6, 4),
        } * self.intrinsics_scale;
        let fx = (o.select(1, 0) + self.focal_bias[0]).softplus() * w;
        let fy = (o.select(1, 1) + self.focal_bias[1]).softplus() * h;
        // Continuous principal point (o + 0.5)·W, converted to the integer-pixel-centre convention.
        let cx = (o.select(1, 2) + 0.5) * w - 0.5;
        let cy = (o.select(1, 3) + 0.5) * h - 0.5;
        let k = intrinsics_matrix(&fx, &fy, &cx, &cy);
        PoseOutput { b_from_a, k, pose6 }
    }
}

/// N×3×3 K from N-vectors fx, fy, cx, cy (skew 0).
pub fn intrinsics_matrix(fx: &Tensor, fy: &Tensor, cx: &Tensor, cy: &Tensor) -> Tensor {
    let z = fx.zeros_like();
    let o = fx.ones_like();
    Tensor::stack(&[fx, &z, cx, &z, fy, cy, &z, &z, &o], 1).view([-1, 3, 3])
}

/// The inverse of rigid transforms `b_from_a` (N×3×4 `[R | t]`, R a rotation): `a_from_b` =
/// `[Rᵀ | −Rᵀ·t]`, N×3×4, in the same translation units. Differentiable.
pub fn inverse_pose(b_from_a: &Tensor) -> Tensor {
    let r_t = b_from_a.narrow(2, 0, 3).transpose(1, 2);
    let t = b_from_a.narrow(2, 3, 1);
    let t_inv = -r_t.matmul(&t);
    Tensor::cat(&[r_t, t_inv], 2)
}

/// N×6 (tx, ty, tz, a0, a1, a2) → N×3×4 `[R | t]` with `R = Rx(a0)·Ry(a1)·Rz(a2)`.
pub fn pose_matrix(pose6: &Tensor) -> Tensor {
    let t = pose6.narrow(1, 0, 3).unsqueeze(2);
    let (a, b, c) = (pose6.select(1, 3), pose6.select(1, 4), pose6.select(1, 5));
    let (ca, sa, cb, sb, cc, sc) = (a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin());
    let z = a.zeros_like();
    let o = a.ones_like();
    let rx = Tensor::stack(&[&o, &z, &z, &z, &ca, &(-&sa), &z, &sa, &ca], 1).view([-1, 3, 3]);
    let ry = Tensor::stack(&[&cb, &z, &sb, &z, &o, &z, &(-&sb), &z, &cb], 1).view([-1, 3, 3]);
    let rz = Tensor::stack(&[&cc, &(-&sc), &z, &sc, &cc, &z, &z, &z, &o], 1).view([-1, 3, 3]);
    let r = rx.matmul(&ry).matmul(&rz);
    Tensor::cat(&[r, t], 2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use tch::Device;

    #[test]
    fn pose_matrix_matches_the_cpu_euler_convention() {
        let p6 = Tensor::from_slice(&[0.1f64, -0.2, 0.3, 0.05, -0.4, 0.7]).view([1, 6]);
        let m = pose_matrix(&p6);
        let want = Pose::from_euler([0.05, -0.4, 0.7], [0.1, -0.2, 0.3]).to_3x4();
        for i in 0..3 {
            for j in 0..4 {
                assert!((m.double_value(&[0, i, j]) - want[(i * 4 + j) as usize]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn inverse_pose_undoes_the_transform_on_points() {
        // Two transforms; the inverse maps b_from_a(p) back to p, and matches the CPU inverse.
        let poses = [Pose::from_euler([0.05, -0.4, 0.7], [0.1, -0.2, 0.3]), Pose::from_euler([-0.3, 0.2, 0.01], [-4.0, 0.5, 2.0])];
        let m = Tensor::stack(&poses.iter().map(|p| Tensor::from_slice(&p.to_3x4()).view([3, 4])).collect::<Vec<_>>(), 0);
        let inv = inverse_pose(&m);
        assert_eq!(inv.size(), vec![2, 3, 4]);
        for (n, p) in poses.iter().enumerate() {
            let want = p.inverse().to_3x4();
            for i in 0..3 {
                for j in 0..4 {
                    assert!((inv.double_value(&[n as i64, i, j]) - want[(i * 4 + j) as usize]).abs() < 1e-12);
                }
            }
            let x = [1.5, -0.7, 6.0];
            let y = p.apply(x);
            let back = (0..3).map(|i| {
                (0..3).map(|k| inv.double_value(&[n as i64, i, k]) * y[k as usize]).sum::<f64>() + inv.double_value(&[n as i64, i, 3])
            });
            for (b, want) in back.zip(x) {
                assert!((b - want).abs() < 1e-12, "{b} against {want}");
            }
        }
    }

    #[test]
    fn head_outputs_have_their_documented_ranges() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &[16, 16, 32, 64, 128], &[1, 1, 1, 1], 32, false, false);
        let a = Tensor::randn([2, 3, 64, 96], (Kind::Float, Device::Cpu));
        let o = net.forward_t(&a, &a, false);
        assert_eq!(o.b_from_a.size(), vec![2, 3, 4]);
        assert_eq!(o.k.size(), vec![2, 3, 3]);
        assert!(o.k.select(1, 0).select(1, 0).min().double_value(&[]) > 0.0);
        assert_eq!(o.k.double_value(&[0, 2, 2]), 1.0);
    }

    #[test]
    fn translation_follows_its_scale_and_rotation_stays_at_one_hundredth() {
        // pose6 = (s·o0, s·o1, s·o2, 0.01·o3, 0.01·o4, 0.01·o5) for model.pose_translation_scale s,
        // and the matrix's translation column is that t.
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = PoseNet::new(&vs.root(), &[16, 16, 32, 64, 128], &[1, 1, 1, 1], 32, false, false);
        let a = Tensor::randn([1, 3, 64, 96], (Kind::Float, Device::Cpu));
        let b = Tensor::randn([1, 3, 64, 96], (Kind::Float, Device::Cpu));
        let raw = net.raw(&a, &b, false);
        for s in [0.01, 0.1] {
            net.translation_scale = s;
            let o = net.forward_t(&a, &b, false);
            for i in 0..6 {
                let want = raw.double_value(&[0, i]) * if i < 3 { s } else { 0.01 };
                assert!((o.pose6.double_value(&[0, i]) - want).abs() < 1e-7 * (1.0 + want.abs()), "s {s}, output {i}");
            }
            for i in 0..3 {
                assert!((o.b_from_a.double_value(&[0, i, 3]) - s * raw.double_value(&[0, i])).abs() < 1e-7);
            }
        }
    }

    #[test]
    fn intrinsics_follow_the_scaled_raw_outputs() {
        // fx = softplus(s·o6)·W, fy = softplus(s·o7)·H, cx = (s·o8 + 0.5)·W − 0.5 (pixel-centre
        // convention), cy likewise, evaluated here in f64 from the raw outputs.
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = PoseNet::new(&vs.root(), &[16, 16, 32, 64, 128], &[1, 1, 1, 1], 32, false, false);
        let a = Tensor::randn([1, 3, 64, 96], (Kind::Float, Device::Cpu));
        let b = Tensor::randn([1, 3, 64, 96], (Kind::Float, Device::Cpu));
        for s in [1.0, 0.1] {
            net.intrinsics_scale = s;
            let raw = net.raw(&a, &b, false);
            let o: Vec<f64> = (6..10).map(|i| s * raw.double_value(&[0, i])).collect();
            let softplus = |x: f64| (1.0 + x.exp()).ln();
            let want = [softplus(o[0]) * 96.0, softplus(o[1]) * 64.0, (o[2] + 0.5) * 96.0 - 0.5, (o[3] + 0.5) * 64.0 - 0.5];
            let k = net.forward_t(&a, &b, false).k;
            let got = [k.double_value(&[0, 0, 0]), k.double_value(&[0, 1, 1]), k.double_value(&[0, 0, 2]), k.double_value(&[0, 1, 2])];
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-3 * (1.0 + w.abs()), "scale {s}: {got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn camera_intrinsics_are_one_k_for_every_pair_from_the_shared_numbers() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &[16, 16, 32, 64, 128], &[1, 1, 1, 1], 32, false, false).with_camera_intrinsics(&vs.root());
        // At the start: fx = ln 2·W, fy = ln 2·H, the principal point at the centre.
        let a = Tensor::randn([3, 3, 64, 96], (Kind::Float, Device::Cpu));
        let b = Tensor::randn([3, 3, 64, 96], (Kind::Float, Device::Cpu));
        let k = net.forward_t(&a, &b, false).k;
        let ln2 = 2f64.ln();
        for n in 0..3 {
            let got = [k.double_value(&[n, 0, 0]), k.double_value(&[n, 1, 1]), k.double_value(&[n, 0, 2]), k.double_value(&[n, 1, 2])];
            let want = [ln2 * 96.0, ln2 * 64.0, 47.5, 31.5];
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-4, "pair {n}: {got:?} vs {want:?}");
            }
        }
        // Set the shared numbers to raw (fx, fy, cx, cy) = (0.5, 1.8, 0.02, −0.03) through the
        // gain: fx = softplus(0.5)·96 = 0.974077·96, fy = softplus(1.8)·64 = 1.952978·64,
        // cx = 0.52·96 − 0.5 = 49.42, cy = 0.47·64 − 0.5 = 29.58, for any pair.
        let raw = [0.5f64, 1.8, 0.02, -0.03];
        tch::no_grad(|| {
            let _ = net.camera.as_ref().unwrap().shallow_clone().copy_(&Tensor::from_slice(&raw.map(|r| (r / CAMERA_K_GAIN) as f32)));
        });
        let k = net.forward_t(&a, &b, false).k;
        let want = [0.974077 * 96.0, 1.952978 * 64.0, 49.42, 29.58];
        for n in 0..3 {
            let got = [k.double_value(&[n, 0, 0]), k.double_value(&[n, 1, 1]), k.double_value(&[n, 0, 2]), k.double_value(&[n, 1, 2])];
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-3, "pair {n}: {got:?} vs {want:?}");
            }
        }
        // d(sum of cx over 3 pairs)/d(parameter 2) = 3 pairs × gain × W.
        let p = net.camera.as_ref().unwrap();
        let g = Tensor::run_backward(&[net.forward_t(&a, &b, true).k.select(1, 0).select(1, 2).sum(Kind::Float)], &[p], false, false);
        assert!((g[0].double_value(&[2]) - 3.0 * CAMERA_K_GAIN * 96.0).abs() < 1e-2, "{}", g[0]);
        assert_eq!(g[0].double_value(&[0]), 0.0);
    }

    #[test]
    fn focal_init_starts_the_focal_lengths_at_the_prior() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PoseNet::new(&vs.root(), &[16, 16, 32, 64, 128], &[1, 1, 1, 1], 32, false, false)
            .with_camera_intrinsics(&vs.root())
            .with_focal_init([0.58, 1.92]);
        let a = Tensor::randn([2, 3, 64, 96], (Kind::Float, Device::Cpu));
        let k = net.forward_t(&a, &a, true).k;
        // Raw outputs 0: fx = 0.58·96 = 55.68 px, fy = 1.92·64 = 122.88 px; the principal point
        // stays at the centre (47.5, 31.5).
        let got = [k.double_value(&[1, 0, 0]), k.double_value(&[1, 1, 1]), k.double_value(&[1, 0, 2]), k.double_value(&[1, 1, 2])];
        for (g, w) in got.iter().zip([55.68, 122.88, 47.5, 31.5]) {
            assert!((g - w).abs() < 1e-3, "{got:?}");
        }
        // The mapping's slope at the prior is the softplus's, sigmoid(softplus⁻¹(y)) = 1 − e^−y:
        // d(fy of one pair)/d(parameter 1) = gain·H·(1 − e^−1.92) = 10·64·0.853393.
        let p = net.camera.as_ref().unwrap();
        let g = Tensor::run_backward(&[k.get(0).get(1).get(1)], &[p], false, false);
        let want = CAMERA_K_GAIN * 64.0 * (1.0 - (-1.92f64).exp());
        assert!((g[0].double_value(&[1]) - want).abs() < 1e-2 * want, "{} vs {want}", g[0]);
        // Gordon et al.'s start when no prior is given (checked above) is the prior ln 2.
        let plain = PoseNet::new(&(vs.root() / "plain"), &[16, 16, 32, 64, 128], &[1, 1, 1, 1], 32, false, false)
            .with_focal_init([2f64.ln(), 2f64.ln()]);
        assert!(plain.focal_bias.iter().all(|b| b.abs() < 1e-12), "{:?}", plain.focal_bias);
    }

    #[test]
    fn paper_pose_network_parameter_count() {
        // ResNet18 with a 6-channel stem (11,185,920) + head: 512·256+256, 2·(256·256·9+256),
        // 256·10+10.
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = PoseNet::new(&vs.root(), &[64, 64, 128, 256, 512], &[2, 2, 2, 2], 256, false, false);
        let head = 512 * 256 + 256 + 2 * (256 * 256 * 9 + 256) + 256 * 10 + 10;
        assert_eq!(crate::model::parameter_count(&vs), 11_185_920 + head);
        // DiffNet's pose network: CBAM in each of the 8 blocks, 2·c·(c/16) + 98 each. The CBAM
        // paper (Woo et al. 2018, Table 4) gives ResNet18 + CBAM as 11.78 M parameters with
        // the 1000-class fc (513,000) and a 3-channel stem (9,408 fewer than 6 channels).
        let cbam: i64 = [64i64, 64, 128, 128, 256, 256, 512, 512].iter().map(|c| 2 * c * (c / 16) + 98).sum();
        assert_eq!(cbam, 87_824);
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = PoseNet::new(&vs.root(), &[64, 64, 128, 256, 512], &[2, 2, 2, 2], 256, true, false);
        let n = crate::model::parameter_count(&vs);
        assert_eq!(n, 11_185_920 + cbam + head);
        let published = (n - head - 9_408 + 513_000) as f64 / 1e6;
        assert!((published - 11.78).abs() < 0.005, "{published}");
    }
}
