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
        }
    }

    /// Clears the gradients and computes the self-supervised loss of `batch` (SfM smoothness
    /// weight `smooth`): the scalar graph to back-propagate and its value L_t.
    pub fn loss(&mut self, learner: &Learner, batch: &[&Sample], smooth: f64) -> Result<(Tensor, f64)> {
        self.opt.zero_grad();
        let (loss, _terms) = learner.loss(batch, smooth)?;
        let l_t = loss.double_value(&[]);
        Ok((loss, l_t))
    }

    /// Back-propagates `loss` and updates the weights; regularising, the penalty's gradient
    /// `γ·D_t·|θ|·sign(θ − θ_{t−1})` joins the loss's and the anchor moves to θ_t, in the
    /// optimiser's pass over memory. Returns L_reg (0 without the regulariser).
    pub fn update(&mut self, loss: &Tensor, d_t: f64) -> f64 {
        loss.backward();
        if self.regularise {
            let scale = self.reg.gamma * penalty_weight(d_t, self.dt_cap);
            self.opt.step_with_penalty(&mut self.reg, scale)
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
    use super::penalty_weight;

    #[test]
    fn the_cap_bounds_d_t_in_the_penalty_only_when_set() {
        assert_eq!(penalty_weight(250.0, 0.0), 250.0);
        assert_eq!(penalty_weight(250.0, 10.0), 10.0);
        assert_eq!(penalty_weight(3.0, 10.0), 3.0);
    }
}
