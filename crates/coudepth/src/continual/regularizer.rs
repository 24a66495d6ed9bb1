//! Regularisation with soft task boundaries (METHOD.md §3.2): importance Ω = |θ| (detached, at the
//! current value), `L_reg = Σ Ω·|θ − θ_anchor|` over every trainable parameter (BN running
//! statistics excluded), added as `γ·D_t·L_reg`. The anchor is the parameters one optimiser step
//! earlier: one extra copy, updated in place, no extra forward or backward pass.

use crate::model::trainable;
use tch::{Kind, Tensor, nn};

/// The anchor copy and the penalty.
pub struct Regularizer {
    /// γ (paper: 1e-2).
    pub gamma: f64,
    names: Vec<String>,
    params: Vec<Tensor>,
    anchor: Vec<Tensor>,
}

/// The sum of [`Regularizer::apply_one`] terms as a number: one read at the end (a device sync
/// on GPUs), not one per parameter.
pub fn total(terms: &[Tensor]) -> f64 {
    if terms.is_empty() { 0.0 } else { Tensor::stack(terms, 0).sum(Kind::Double).double_value(&[]) }
}

impl Regularizer {
    /// Anchor = the current parameters (so the first penalty is 0).
    pub fn new(vs: &nn::VarStore, gamma: f64) -> Self {
        let vars = trainable(vs);
        let anchor = vars.iter().map(|(_, t)| t.detach().copy()).collect();
        let (names, params) = vars.into_iter().unzip();
        Regularizer { gamma, names, params, anchor }
    }

    /// L_reg = Σ_i |θ_i|.detach() · |θ_i − anchor_i| (a scalar attached to θ).
    pub fn penalty(&self) -> Tensor {
        let mut total: Option<Tensor> = None;
        for (p, a) in self.params.iter().zip(&self.anchor) {
            let term = (p.detach().abs() * (p - a).abs()).sum(Kind::Float);
            total = Some(match total {
                Some(t) => t + term,
                None => term,
            });
        }
        total.unwrap_or_else(|| Tensor::zeros([], (Kind::Float, tch::Device::Cpu)))
    }

    /// The continual step after `backward()`: adds the penalty's gradient
    /// `scale · |θ|·sign(θ − anchor)` (scale = γ·D_t; Ω = |θ| detached, so this is exactly the
    /// autograd gradient of `scale · L_reg`) to every parameter's gradient, copies θ into the
    /// anchor, and returns L_reg (before the copy). No autograd graph is built for the penalty.
    /// [`crate::train::Adam::step_with_penalty`] does the same inside the optimiser's pass.
    pub fn apply(&mut self, scale: f64) -> f64 {
        let terms: Vec<Tensor> = (0..self.params.len()).map(|i| self.apply_one(i, scale)).collect();
        total(&terms)
    }

    /// [`Self::apply`] for the `i`-th parameter (in name order): its L_reg term, a scalar
    /// tensor on the parameter's device.
    pub fn apply_one(&mut self, i: usize, scale: f64) -> Tensor {
        let (v, mut w) = self.direction_one(i);
        if scale != 0.0 {
            let mut g = self.params[i].grad();
            if g.defined() {
                tch::no_grad(|| {
                    let _ = w.g_mul_scalar_(scale);
                    let _ = g.g_add_(&w);
                });
            }
        }
        v
    }

    /// The `i`-th parameter's L_reg term and penalty direction `w = |θ|·sign(θ − anchor)` (the
    /// gradient of L_reg), then θ copied into the anchor. Few passes over memory: diff, w in
    /// place, a fused dot for the value.
    fn direction_one(&mut self, i: usize) -> (Tensor, Tensor) {
        let (p, a) = (&self.params[i], &mut self.anchor[i]);
        tch::no_grad(|| {
            let diff = p - &*a;
            let mut w = p.abs();
            let _ = w.g_mul_(&diff.sign());
            let v = w.view([-1]).dot(&diff.view([-1]));
            a.copy_(p);
            (v, w)
        })
    }

    /// The decoupled form's first half (`online.reg_update = "decoupled"`), before the
    /// optimiser's step: for every parameter the penalty's gradient direction
    /// `w = |θ|·sign(θ − anchor)`, then θ is copied into the anchor. Returns L_reg (before the
    /// copy) and the `w`s, for [`Self::pull`] after the optimiser has stepped.
    pub fn pulls(&mut self) -> (f64, Vec<Tensor>) {
        let (terms, ws): (Vec<Tensor>, Vec<Tensor>) = (0..self.params.len()).map(|i| self.direction_one(i)).unzip();
        (total(&terms), ws)
    }

    /// The decoupled form's second half: θ −= `step`·w for the `w`s of [`Self::pulls`]
    /// (`step` = lr·γ·D_t).
    pub fn pull(&self, ws: &[Tensor], step: f64) {
        if step == 0.0 {
            return;
        }
        tch::no_grad(|| {
            for (p, w) in self.params.iter().zip(ws) {
                let _ = p.shallow_clone().g_add_(&(w * -step));
            }
        });
    }

    /// Names of the regularised parameters, sorted (the order of [`crate::train::Adam`]'s).
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The anchor of the `i`-th parameter.
    pub fn anchor(&self, i: usize) -> &Tensor {
        &self.anchor[i]
    }

    /// Copies the current parameters into the anchor in place (call right before the optimiser
    /// step, so that the next step's anchor is this step's pre-update value).
    pub fn update_anchor(&mut self) {
        tch::no_grad(|| {
            for (p, a) in self.params.iter().zip(self.anchor.iter_mut()) {
                a.copy_(p);
            }
        });
    }

    /// The anchor as named tensors (`anchor.<var>`), for checkpoints.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        self.names.iter().zip(&self.anchor).map(|(n, a)| (format!("anchor.{n}"), a.shallow_clone())).collect()
    }

    /// Restores the anchor from named tensors.
    pub fn load_state(&mut self, tensors: &[(String, Tensor)]) -> crate::Result<()> {
        for (n, a) in self.names.iter().zip(self.anchor.iter_mut()) {
            let key = format!("anchor.{n}");
            let t = tensors
                .iter()
                .find(|(k, _)| *k == key)
                .ok_or_else(|| crate::Error::Training(format!("checkpoint lacks regulariser anchor '{key}'")))?;
            tch::no_grad(|| a.copy_(&t.1));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::Adam;
    use tch::Device;

    #[test]
    fn penalty_and_gradient_by_hand() {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root().var("w", &[3], nn::Init::Const(0.0));
        tch::no_grad(|| p.shallow_clone().copy_(&Tensor::from_slice(&[0.5f32, -2.0, 1.0])));
        let mut reg = Regularizer::new(&vs, 0.01);
        // Anchor = θ: penalty 0.
        assert_eq!(reg.penalty().double_value(&[]), 0.0);
        // Move θ to (1, -1, 1) keeping the anchor (0.5, -2, 1).
        tch::no_grad(|| p.shallow_clone().copy_(&Tensor::from_slice(&[1.0f32, -1.0, 1.0])));
        // Σ |θ|·|θ − a| = 1·0.5 + 1·1 + 1·0 = 1.5.
        let pen = reg.penalty();
        assert!((pen.double_value(&[]) - 1.5).abs() < 1e-6);
        // d/dθ = |θ|·sign(θ − a) (Ω detached) = (1, 1, 0).
        let d_t = 2.0;
        (pen * (reg.gamma * d_t)).backward();
        let g = p.grad();
        let want = [0.02, 0.02, 0.0];
        for (i, w) in want.iter().enumerate() {
            assert!((g.double_value(&[i as i64]) - w).abs() < 1e-6, "{i}: {}", g.double_value(&[i as i64]));
        }
        reg.update_anchor();
        assert_eq!(reg.penalty().double_value(&[]), 0.0);
    }

    #[test]
    fn the_decoupled_pull_by_hand() {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root().var("w", &[3], nn::Init::Const(0.0));
        tch::no_grad(|| p.shallow_clone().copy_(&Tensor::from_slice(&[1.0f32, -1.0, 1.0])));
        let mut reg = Regularizer::new(&vs, 0.01);
        // θ = (0.5, −2, 1) against the anchor (1, −1, 1): θ − a = (−0.5, −1, 0).
        tch::no_grad(|| p.shallow_clone().copy_(&Tensor::from_slice(&[0.5f32, -2.0, 1.0])));
        let (l_reg, ws) = reg.pulls();
        // L_reg = 0.5·0.5 + 2·1 + 1·0 = 2.25; w = |θ|·sign(θ − a) = (−0.5, −2, 0).
        assert!((l_reg - 2.25).abs() < 1e-6, "{l_reg}");
        assert_eq!(Vec::<f32>::try_from(&ws[0]).unwrap(), vec![-0.5, -2.0, 0.0]);
        // The anchor is θ before the pull; the pull moves θ by −0.1·w = (0.05, 0.2, 0).
        reg.pull(&ws, 0.1);
        let got = Vec::<f32>::try_from(&p.detach()).unwrap();
        for (g, w) in got.iter().zip([0.55f32, -1.8, 1.0]) {
            assert!((g - w).abs() < 1e-6, "{got:?}");
        }
        let a = Vec::<f32>::try_from(reg.anchor(0)).unwrap();
        assert_eq!(a, vec![0.5, -2.0, 1.0]);
    }

    #[test]
    fn the_fused_step_equals_the_autograd_penalty() {
        // Same θ, anchor and D_t: apply() adds exactly the gradient autograd gives, and returns L_reg.
        let setup = || {
            let vs = nn::VarStore::new(Device::Cpu);
            let p = vs.root().var("w", &[4], nn::Init::Const(0.0));
            tch::no_grad(|| p.shallow_clone().copy_(&Tensor::from_slice(&[0.5f32, -2.0, 1.0, 3.0])));
            let reg = Regularizer::new(&vs, 0.01);
            tch::no_grad(|| p.shallow_clone().copy_(&Tensor::from_slice(&[1.0f32, -1.0, 1.0, 2.5])));
            (vs, p, reg)
        };
        let (_v1, p1, reg1) = setup();
        let base = |p: &Tensor| (p * Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0])).sum(Kind::Float);
        (base(&p1) + reg1.penalty() * (0.01 * 3.0)).backward();
        let (_v2, p2, mut reg2) = setup();
        base(&p2).backward();
        let l_reg = reg2.apply(0.01 * 3.0);
        // Σ|θ|·|θ − a| = 1·0.5 + 1·1 + 0 + 2.5·0.5 = 2.75.
        assert!((l_reg - 2.75).abs() < 1e-6, "{l_reg}");
        assert!((p1.grad() - p2.grad()).abs().max().double_value(&[]) < 1e-7);
        // The anchor is now θ.
        assert_eq!(reg2.penalty().double_value(&[]), 0.0);
    }

    #[test]
    fn with_zero_novelty_the_update_equals_plain_adam() {
        let run = |use_reg: bool| {
            let vs = nn::VarStore::new(Device::Cpu);
            let p = vs.root().var("w", &[4], nn::Init::Const(0.3));
            let mut opt = Adam::new(&vs, 0.05, 0.9, 0.99);
            let mut reg = Regularizer::new(&vs, 0.01);
            for step in 0..5 {
                opt.zero_grad();
                let x = Tensor::from_slice(&[1.0f32, -2.0, 3.0, 0.5]) * (step as f64 + 1.0);
                let loss = (&p * x).sum(Kind::Float).square();
                loss.backward();
                if use_reg {
                    // D_t = 0: the fused step adds nothing and only moves the anchor.
                    reg.apply(reg.gamma * 0.0);
                }
                opt.step();
            }
            Vec::<f32>::try_from(&p.detach()).unwrap()
        };
        assert_eq!(run(false), run(true));
    }
}
