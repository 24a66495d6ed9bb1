//! Can the SfM depth network learn the synthetic world's depth at all, given the depth itself?
//! Trains the depth network of an SfM config (tiny preset, the demo's groups unless overridden)
//! with ground truth instead of the self-supervised loss: the scale-invariant log loss of
//! Eigen et al. 2014 with λ = 1, mean over valid pixels of (ln d − ln d*)² − (mean of
//! (ln d − ln d*))², which ignores the scale as median scaling does. Same pre-training frames,
//! batch size, learning rate and number of steps as `coudepth pretrain --mode sfm`. Then prints
//! the median-scaled AbsRel on both test sets with the constant and mean-map baselines. If this
//! network beats the mean map and the self-supervised one does not, the self-supervision is what
//! fails, not the network (issue 17).
//!
//! `cargo run --release -p coudepth --example supervised_depth -- [key=value ...]`
use coudepth::config::Mode;
use coudepth::data::Sample;
use coudepth::data::groups::{pretrain_groups, split_samples};
use coudepth::data::splits::Split;
use coudepth::data::tensor;
use coudepth::eval::suite::{TestSet, baseline_rows, eval_rows};
use coudepth::rng::SeededRng;
use coudepth::train::{Adam, Learner};
use tch::{Device, Kind, Tensor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut cfg = coudepth::Config::tiny();
    cfg.mode = Mode::Sfm;
    cfg.set("data.online_group=indoor")?;
    cfg.set("data.other_group=outdoor")?;
    cfg.set("pretrain.lr=2e-4")?;
    for kv in std::env::args().skip(1) {
        cfg.set(&kv)?;
    }
    cfg.validate()?;
    coudepth::rng::seed_torch(cfg.seed);
    let mut train: Vec<Sample> = Vec::new();
    for g in pretrain_groups(&cfg) {
        train.extend(split_samples(&cfg, g, Split::Pretrain)?);
    }
    let learner = Learner::new(&cfg, Device::Cpu)?;
    let Learner::Sfm(l) = &learner else { return Err("SfM mode expected".into()) };
    let mut opt = Adam::new(learner.vs(), cfg.pretrain.lr, cfg.pretrain.beta1, cfg.pretrain.beta2);
    let mut rng = SeededRng::derive(cfg.seed, 0x5_0BE7);
    let bs = cfg.pretrain.batch_size;
    let mut order: Vec<usize> = (0..train.len()).collect();
    let (mut step, mut recent) = (0, Vec::new());
    for epoch in 0..cfg.pretrain.epochs {
        rng.shuffle(&mut order);
        for chunk in order.chunks(bs) {
            let frames: Vec<&coudepth::data::Frame> =
                chunk.iter().filter_map(|&i| if let Sample::Video(v) = &train[i] { Some(&v.t) } else { None }).collect();
            let gts: Vec<Tensor> = chunk
                .iter()
                .filter_map(|&i| match &train[i] {
                    Sample::Video(v) => v.depth_t.as_ref(),
                    _ => None,
                })
                .map(|g| Tensor::from_slice(&g.data).view([1, 1, g.height as i64, g.width as i64]))
                .collect();
            if frames.len() != gts.len() || frames.is_empty() {
                continue;
            }
            let x = tensor::batch(&frames, Device::Cpu)?;
            let gt = Tensor::cat(&gts, 0);
            let valid = gt.gt(0.0).logical_and(&gt.lt(80.0)).to_kind(Kind::Float);
            let disp = l.disparity(&x, true);
            let d = (-disp.log() - gt.clamp_min(1e-3).log()) * &valid;
            let n = valid.sum_dim_intlist(&[1i64, 2, 3][..], false, Kind::Float).clamp_min(1.0);
            let mean = d.sum_dim_intlist(&[1i64, 2, 3][..], false, Kind::Float) / &n;
            let sq = (&d * &d).sum_dim_intlist(&[1i64, 2, 3][..], false, Kind::Float) / &n;
            let loss = (sq - &mean * &mean).mean(Kind::Float);
            opt.zero_grad();
            loss.backward();
            opt.step();
            recent.push(loss.double_value(&[]));
            step += 1;
        }
        let k = recent.len().min(50);
        println!(
            "epoch {epoch}: {step} steps, scale-invariant loss (last {k}) {:.4}",
            recent[recent.len() - k..].iter().sum::<f64>() / k as f64
        );
    }
    let sets = [TestSet::load(&cfg, cfg.data.online_group)?, TestSet::load(&cfg, cfg.data.other_group)?];
    let mut rows = baseline_rows(&cfg, &sets, Device::Cpu)?;
    rows.push(("supervised".into(), eval_rows(&cfg, &learner, &sets)?));
    for (name, row) in &rows {
        let cells: Vec<String> = row.iter().map(|(set, r)| format!("{set} {:.4}", r.mean.abs_rel)).collect();
        println!("{name:>12}: median-scaled AbsRel {}", cells.join(", "));
    }
    Ok(())
}
