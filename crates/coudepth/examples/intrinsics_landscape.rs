//! Diagnostic for learned SfM intrinsics: is a K a minimum of the photometric loss?
//!
//! For test pairs of an SfM run, the photometric loss (both directions, auto-mask, METHOD.md
//! §2.3) is evaluated with several intrinsics — the run's predicted K, the true K, and the true
//! K with scaled focal lengths — each time after re-fitting a free 6-dof pose per direction
//! (150 Adam steps from the pose network's pose). Depth is the run's prediction; with
//! ground-truth depth, `intrinsics_gt_depth GROUP profile` moves each of the four intrinsics.
//!
//! `cargo run --release -p coudepth --example intrinsics_landscape -- RUN`

use coudepth::data::splits::Group;
use coudepth::data::{Sample, tensor};
use coudepth::eval::suite::TestSet;
use coudepth::geometry::warp::k_tensor;
use coudepth::loss::sfm::sfm_loss;
use coudepth::model::pose::pose_matrix;
use coudepth::model::sfm_disparity;
use coudepth::train::{Adam, Learner};
use tch::{Device, Kind, Tensor, nn};

type Res<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let run = std::path::PathBuf::from(args.first().ok_or("usage: intrinsics_landscape RUN")?);
    let cfg = coudepth::Config::load(&run.join("config.toml"))?;
    let mut learner = Learner::new(&cfg, Device::Cpu)?;
    coudepth::train::checkpoint::load_model(&run.join("checkpoint"), learner.vs_mut())?;
    let Learner::Sfm(s) = &learner else { return Err("an SfM run is needed".into()) };
    // (label, fx factor, fy factor, start from the predicted K).
    let variants = [
        ("predicted K", 1.0, 1.0, true),
        ("true K", 1.0, 1.0, false),
        ("true, fx x0.7", 0.7, 1.0, false),
        ("true, fx x1.4", 1.4, 1.0, false),
        ("true, fy x0.5", 1.0, 0.5, false),
        ("true, fy x2", 1.0, 2.0, false),
        ("true, f x0.6", 0.6, 0.6, false),
    ];
    for g in ["outdoor", "indoor"] {
        let ts = TestSet::load(&cfg, Group::parse(g)?)?;
        let mut sums = vec![0.0; variants.len()];
        let mut n = 0.0f64;
        for x in ts.samples.iter().step_by(5).take(8) {
            let Sample::Video(v) = x else { continue };
            let Some(k_true) = v.k else { continue };
            let a = tensor::batch(&[&v.t], Device::Cpu)?;
            let b = tensor::batch(&[&v.t1], Device::Cpu)?;
            let (disp_t, disp_t1, k_pred, init) = tch::no_grad(|| {
                let (_, _, k) = s.poses(&a, &b, false);
                let f = s.pose.forward_t(&a, &b, false).pose6;
                let r = s.pose.forward_t(&b, &a, false).pose6;
                (sfm_disparity(&s.depth.forward_t(&a, false)), sfm_disparity(&s.depth.forward_t(&b, false)), k, (f, r))
            });
            let k_true = k_tensor(&k_true, Kind::Float).unsqueeze(0);
            for (i, (_, sx, sy, pred)) in variants.iter().enumerate() {
                let factor = Tensor::from_slice(&[*sx as f32, 1.0, 1.0, 1.0, *sy as f32, 1.0, 1.0, 1.0, 1.0]).view([1, 3, 3]);
                let k = if *pred { &k_pred * factor } else { &k_true * factor };
                let vs = nn::VarStore::new(Device::Cpu);
                let pf = vs.root().var("f", &[1, 6], nn::Init::Const(0.0));
                let pr = vs.root().var("r", &[1, 6], nn::Init::Const(0.0));
                tch::no_grad(|| {
                    pf.shallow_clone().copy_(&init.0);
                    pr.shallow_clone().copy_(&init.1);
                });
                let mut opt = Adam::new(&vs, 1e-3, 0.9, 0.99);
                let mut last = 0.0;
                for _ in 0..150 {
                    opt.zero_grad();
                    let l = sfm_loss(&a, &b, &disp_t, &disp_t1, &k, &pose_matrix(&pf), &pose_matrix(&pr), &cfg.loss, 0.0, false, 1.0);
                    last = l.photo.double_value(&[]);
                    l.photo.backward();
                    opt.step();
                }
                sums[i] += last;
            }
            n += 1.0;
        }
        println!("{g}: predicted depth, pose re-fitted per K, mean photometric loss over {n} pairs");
        for (i, (label, ..)) in variants.iter().enumerate() {
            println!("  {label:14} {:.4}", sums[i] / n.max(1.0));
        }
    }
    Ok(())
}
