//! The continual step of one online update (METHOD.md §3): the self-supervised loss of the
//! batch → D_t from the loss tracker's pre-step statistics → backward → the optimiser's update,
//! with `γ·D_t·L_reg` for the regularising methods folded into its pass → the tracker update.
//! [`crate::train::online::OnlineSession::step`] adds replay mixing, the deployment guard and
//! replay admission around it; `coudepth bench` times it as it is.

use super::adam::{Adam, AnchoredPenalty};
use super::learner::Learner;
use crate::config::OnlineConfig;
use crate::continual::{LossTracker, Regularizer};
use crate::data::sample::Sample;
use crate::error::Result;
use tch::Tensor;

/// The regulariser as the optimiser sees it: an anchored magnitude penalty.
impl AnchoredPenalty for Regularizer {
    fn names(&self) -> &[String] {
        Regularizer::names(self)
    }
    fn anchor(&self, i: usize) -> &Tensor {
        Regularizer::anchor(self, i)
    }
    fn apply_one(&mut self, i: usize, scale: f64) -> Tensor {
        Regularizer::apply_one(self, i, scale)
    }
    fn apply(&mut self, scale: f64) -> f64 {
        Regularizer::apply(self, scale)
    }
}

/// The optimiser and the regulariser's anchor of an online learner, and how one update runs.
pub struct ContinualStep {
    /// Adam over the learner's trainable variables.
    pub opt: Adam,
    /// The anchor θ_{t−1} (kept for every method, so that checkpoints have one layout).
    pub reg: Regularizer,
    /// Whether updates add γ·D_t·L_reg (Reg. and Prop.).
    pub regularise: bool,
    /// Cap on D_t in the penalty's weight (`online.reg_dt_cap`; 0 = none).
    pub dt_cap: f64,
    /// Through Adam (the paper's) or decoupled from it (`online.reg_update`).
    pub reg_update: crate::config::RegUpdate,
    /// BN in training mode during the step's forward (`online.batch_norm = "train"`), else
    /// the running statistics, frozen.
    pub bn_train: bool,
}

impl ContinualStep {
    /// Fresh Adam moments and an anchor at the learner's current weights, with the online
    /// settings `o` (lr, β1, β2, γ).
    pub fn new(learner: &Learner, o: &OnlineConfig, regularise: bool) -> ContinualStep {
        ContinualStep {
            opt: Adam::new(learner.vs(), o.lr, o.beta1, o.beta2),
            reg: Regularizer::new(learner.vs(), o.gamma),
            regularise,
            dt_cap: o.reg_dt_cap,
            reg_update: o.reg_update,
            bn_train: o.batch_norm.batch_statistics(),
        }
    }

    /// Clears the gradients and computes the self-supervised loss of `batch` (SfM smoothness
    /// weight `smooth`), BN as `online.batch_norm` says: the scalar graph to back-propagate and
    /// its value L_t.
    pub fn loss(&mut self, learner: &Learner, batch: &[&Sample], smooth: f64) -> Result<(Tensor, f64)> {
        self.opt.zero_grad();
        let (loss, _terms) = learner.loss_t(batch, smooth, self.bn_train)?;
        let l_t = loss.double_value(&[]);
        Ok((loss, l_t))
    }

    /// Back-propagates `loss` and updates the weights; regularising, the penalty's gradient
    /// `γ·D_t·|θ|·sign(θ − θ_{t−1})` joins the loss's and the anchor moves to θ_t, in the
    /// optimiser's pass over memory, or (`reg_update = decoupled`) Adam steps on the loss alone
    /// and θ then moves by −lr·γ·D_t·|θ|·sign(θ − θ_{t−1}). Returns L_reg (0 without the
    /// regulariser).
    pub fn update(&mut self, loss: &Tensor, d_t: f64) -> f64 {
        loss.backward();
        if self.regularise {
            let scale = self.reg.gamma * penalty_weight(d_t, self.dt_cap);
            match self.reg_update {
                crate::config::RegUpdate::Adam => self.opt.step_with_penalty(&mut self.reg, scale),
                crate::config::RegUpdate::Decoupled => {
                    let (l_reg, ws) = self.reg.pulls();
                    self.opt.step();
                    self.reg.pull(&ws, self.opt.lr * scale);
                    l_reg
                }
            }
        } else {
            self.opt.step();
            0.0
        }
    }

    /// One whole step on `batch` with no guard and no replay: loss, D_t from `tracker`'s
    /// pre-step statistics, update, tracker update. Returns (L_t, D_t, L_reg).
    pub fn run(&mut self, learner: &Learner, batch: &[&Sample], smooth: f64, tracker: &mut LossTracker) -> Result<(f64, f64, f64)> {
        let (loss, l_t) = self.loss(learner, batch, smooth)?;
        let d_t = tracker.distance(l_t);
        let l_reg = self.update(&loss, d_t);
        tracker.update(l_t);
        Ok((l_t, d_t, l_reg))
    }
}

/// The D_t that weighs the penalty: D_t itself, or at most `cap` when `cap` > 0.
pub fn penalty_weight(d_t: f64, cap: f64) -> f64 {
    if cap > 0.0 { d_t.min(cap) } else { d_t }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RegUpdate;
    use crate::data::synthetic::{Domain, Sequence};

    /// One step from the same network `init` with a huge D_t (a tracker far below the loss):
    /// FT, the paper's in-Adam penalty, and the decoupled one. Returns each run's second moments
    /// and weights after a first plain step (so that θ − θ_{t−1} ≠ 0) and the regularised one.
    fn second_step(init: &Learner, update: Option<RegUpdate>) -> (Vec<Tensor>, Vec<Tensor>) {
        let mut cfg = crate::Config::tiny();
        // A copy of one initial network, not a re-seeded one: tests seeding libtorch's global
        // generator in parallel could change a re-seeded start.
        let mut learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        learner.vs_mut().copy(init.vs()).unwrap();
        cfg.online.reg_update = update.unwrap_or(RegUpdate::Adam);
        let mut step = ContinualStep::new(&learner, &cfg.online, false);
        let seq = Sequence::new(Domain::parse("city").unwrap(), 1, 3);
        let (a, b) = (Sample::Stereo(seq.stereo(0, 96, 64)), Sample::Stereo(seq.stereo(1, 96, 64)));
        let mut calm = LossTracker::new(0.2, 1.0, 0.1, false);
        step.run(&learner, &[&a], 0.0, &mut calm).unwrap();
        step.regularise = update.is_some();
        let mut surprised = LossTracker::new(0.0, 1e-8, 0.1, false);
        step.run(&learner, &[&b], 0.0, &mut surprised).unwrap();
        let v = step.opt.state_tensors().into_iter().filter(|(n, _)| n.starts_with("v.")).map(|(_, t)| t.copy()).collect();
        let w = crate::model::trainable(learner.vs()).into_iter().map(|(_, t)| t.detach().copy()).collect();
        (v, w)
    }

    #[test]
    fn the_decoupled_penalty_stays_out_of_adams_moments() {
        let max_diff = |x: &[Tensor], y: &[Tensor]| x.iter().zip(y).map(|(a, b)| (a - b).abs().max().double_value(&[])).fold(0.0, f64::max);
        let init = Learner::new(&crate::Config::tiny(), tch::Device::Cpu).unwrap();
        let (v_ft, w_ft) = second_step(&init, None);
        let (v_adam, _) = second_step(&init, Some(RegUpdate::Adam));
        let (v_dec, w_dec) = second_step(&init, Some(RegUpdate::Decoupled));
        // In Adam, a penalty gradient of γ·D_t·|θ| (D_t ~ 1e3 here) swamps the second moment …
        let penalty_in_v = max_diff(&v_adam, &v_ft);
        assert!(penalty_in_v > 1e-6, "the in-Adam penalty left v unchanged");
        // … decoupled, v is the loss's alone (up to the summation order of libtorch's kernels,
        // which parallel tests can change by changing the global thread count: ~1e-6 of v), and
        // the weights still feel the pull.
        let v_max = v_ft.iter().map(|t| t.abs().max().double_value(&[])).fold(0.0, f64::max);
        let dec_in_v = max_diff(&v_dec, &v_ft);
        assert!(dec_in_v <= 1e-4 * v_max, "decoupled v moved by {dec_in_v} (largest v {v_max}; the in-Adam penalty: {penalty_in_v})");
        assert!(max_diff(&w_dec, &w_ft) > 0.0, "the decoupled pull moved nothing");
    }

    /// Inference-mode BN normalises each sample with the running statistics alone, so the
    /// samples of a batch no longer see each other: the loss of the pair is the mean of each one's
    /// loss (the stereo loss is a mean over the batch's equally many pixels). In training mode the
    /// batch's own statistics couple them, and the step moves the running statistics.
    #[test]
    fn a_frozen_batch_norm_step_treats_samples_alone_and_keeps_the_running_statistics() {
        let mut cfg = crate::Config::tiny();
        let learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        let seq = Sequence::new(Domain::parse("city").unwrap(), 1, 3);
        let (a, b) = (Sample::Stereo(seq.stereo(0, 96, 64)), Sample::Stereo(seq.stereo(2, 96, 64)));
        let loss_of = |step: &mut ContinualStep, batch: &[&Sample]| tch::no_grad(|| step.loss(&learner, batch, 0.0).unwrap().1);
        let buffers = || learner.buffers().iter().map(|t| t.copy()).collect::<Vec<_>>();
        let same = |x: &[Tensor], y: &[Tensor]| x.iter().zip(y).all(|(p, q)| p.equal(q));
        let start = buffers();
        assert!(!start.is_empty(), "the tiny network has no BN running statistics to test with");

        cfg.online.batch_norm = crate::config::OnlineBatchNorm::Frozen;
        let mut frozen = ContinualStep::new(&learner, &cfg.online, false);
        let (la, lb, lab) = (loss_of(&mut frozen, &[&a]), loss_of(&mut frozen, &[&b]), loss_of(&mut frozen, &[&a, &b]));
        assert!((lab - 0.5 * (la + lb)).abs() <= 1e-5 * lab.abs(), "frozen: pair {lab}, alone {la} and {lb}");
        assert!(same(&buffers(), &start), "a frozen-BN loss moved the running statistics");
        let trainable_before: Vec<Tensor> = crate::model::trainable(learner.vs()).into_iter().map(|(_, t)| t.detach().copy()).collect();
        let mut tracker = LossTracker::new(0.2, 1.0, 0.1, false);
        frozen.run(&learner, &[&a], 0.0, &mut tracker).unwrap();
        assert!(same(&buffers(), &start), "a frozen-BN step moved the running statistics");
        let trainable_after: Vec<Tensor> = crate::model::trainable(learner.vs()).into_iter().map(|(_, t)| t.detach().copy()).collect();
        assert!(!same(&trainable_after, &trainable_before), "a frozen-BN step learned nothing");

        cfg.online.batch_norm = crate::config::OnlineBatchNorm::Train;
        let mut train = ContinualStep::new(&learner, &cfg.online, false);
        let (la, lb, lab) = (loss_of(&mut train, &[&a]), loss_of(&mut train, &[&b]), loss_of(&mut train, &[&a, &b]));
        assert!((lab - 0.5 * (la + lb)).abs() > 1e-4 * lab.abs(), "training mode: pair {lab}, alone {la} and {lb}");
        assert!(!same(&buffers(), &start), "training-mode losses left the running statistics as they were");
    }

    #[test]
    fn the_cap_bounds_d_t_in_the_penalty_only_when_set() {
        assert_eq!(penalty_weight(250.0, 0.0), 250.0);
        assert_eq!(penalty_weight(250.0, 10.0), 10.0);
        assert_eq!(penalty_weight(3.0, 10.0), 3.0);
    }
}
