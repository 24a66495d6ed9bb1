//! Adam written over the VarStore's trainable variables, so that its moments can be saved and
//! restored exactly (PyTorch's update rule: `θ ← θ − lr/(1−β1ᵗ) · m / (√v/√(1−β2ᵗ) + ε)`).

use super::fused::{self, AdamStep, Slot};
use crate::error::{Error, Result};
use std::collections::HashMap;
use tch::{Tensor, nn};

/// A penalty the optimiser's pass can fold in: `Σ_i |θ_i|·|θ_i − anchor_i|` over the
/// optimiser's parameters (METHOD.md §3.2's magnitude regulariser), whose gradient
/// `scale·|θ|·sign(θ − anchor)` joins the loss's and whose anchor becomes θ before the update.
/// The optimiser knows this contract, not the continual method that provides it.
pub trait AnchoredPenalty {
    /// Names of the parameters covered, sorted (the optimiser's order).
    fn names(&self) -> &[String];
    /// The anchor of the `i`-th parameter (same shape, device and kind).
    fn anchor(&self, i: usize) -> &Tensor;
    /// Adds the `i`-th parameter's penalty gradient (times `scale`) into its gradient, moves its
    /// anchor to θ, and returns its value as a scalar tensor (the unfused path).
    fn apply_one(&mut self, i: usize, scale: f64) -> Tensor;
    /// [`Self::apply_one`] for every parameter; the total value.
    fn apply(&mut self, scale: f64) -> f64;
}

/// The sum of scalar penalty terms as a number: one read at the end (a device sync on GPUs).
pub fn sum_terms(terms: &[Tensor]) -> f64 {
    if terms.is_empty() { 0.0 } else { Tensor::stack(terms, 0).sum(tch::Kind::Double).double_value(&[]) }
}

/// Adam over named trainable variables.
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// β1.
    pub beta1: f64,
    /// β2.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Steps taken.
    pub step: i64,
    names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

pub use crate::model::trainable;

impl Adam {
    /// Fresh state (zero moments) for every trainable variable of `vs`.
    pub fn new(vs: &nn::VarStore, lr: f64, beta1: f64, beta2: f64) -> Self {
        let vars = trainable(vs);
        let m = vars.iter().map(|(_, t)| t.zeros_like()).collect();
        let v = vars.iter().map(|(_, t)| t.zeros_like()).collect();
        let (names, params) = vars.into_iter().unzip();
        Adam { lr, beta1, beta2, eps: 1e-8, step: 0, names, params, m, v }
    }

    /// Clears the gradients of every parameter.
    pub fn zero_grad(&mut self) {
        for p in &self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// One update from the current gradients (parameters without a gradient are skipped).
    pub fn step(&mut self) {
        let _ = self.update(None, true);
    }

    /// [`Self::step`] with libtorch ops only (what runs on other devices; the reference of the
    /// fused pass's tests and benchmark).
    pub fn step_unfused(&mut self) {
        let _ = self.update(None, false);
    }

    /// An anchored penalty's gradient and the update in one pass over memory: the same result
    /// as `penalty.apply(scale)` followed by [`Self::step`] (the penalty's gradient
    /// `scale·|θ|·sign(θ − anchor)` joins the loss's, the anchor becomes θ before the update).
    /// Returns the penalty's value. `penalty` must cover this optimiser's VarStore, in name order
    /// (else it is applied on its own first, then the plain step).
    pub fn step_with_penalty(&mut self, penalty: &mut dyn AnchoredPenalty, scale: f64) -> f64 {
        if penalty.names() != self.names.as_slice() {
            let l = penalty.apply(scale);
            self.step();
            return l;
        }
        self.update(Some((penalty, scale)), true)
    }

    fn update(&mut self, mut reg: Option<(&mut dyn AnchoredPenalty, f64)>, allow_fused: bool) -> f64 {
        self.step += 1;
        let bc1 = 1.0 - self.beta1.powi(self.step as i32);
        let bc2 = 1.0 - self.beta2.powi(self.step as i32);
        let step_size = self.lr / bc1;
        let grads: Vec<Tensor> = self.params.iter().map(|p| p.grad()).collect();
        // The fused CPU pass (train::fused) for every parameter it can take.
        let h = AdamStep {
            w1: (1.0 - self.beta1) as f32,
            w2: (1.0 - self.beta2) as f32,
            step_size: step_size as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
            eps: self.eps as f32,
        };
        let scale = reg.as_ref().map(|r| r.1).unwrap_or(0.0);
        let idx: Vec<usize> = (0..self.params.len()).filter(|&i| allow_fused && grads[i].defined()).collect();
        let (l_fused, done) = {
            let anchor = |i: usize| reg.as_ref().map(|r| r.0.anchor(i));
            let slots: Vec<Slot> =
                idx.iter().map(|&i| Slot { p: &self.params[i], g: &grads[i], m: &self.m[i], v: &self.v[i], a: anchor(i) }).collect();
            // SAFETY: the slots are this optimiser's parameters, gradients and moments and the
            // penalty's anchors; no other op runs on them until the step returns (no_grad, this
            // thread; the caller holds the optimiser and the penalty mutably).
            #[allow(unsafe_code)]
            tch::no_grad(|| unsafe { fused::step(&slots, h, scale as f32, tch::get_num_threads().max(1) as usize) })
        };
        let mut fused_done = vec![false; self.params.len()];
        for (&i, d) in idx.iter().zip(done) {
            fused_done[i] = d;
        }
        // Libtorch ops for the rest (other devices, other layouts; parameters without gradient
        // still have their penalty term and anchor copy).
        // θ −= step·m / (√v/√bc2 + ε), written as θ += m / (√v·c1 + c2) with
        // c1 = −1/(step·√bc2), c2 = −ε/step: two temporaries (g², √v) and in-place passes only.
        let c1 = -1.0 / (step_size * bc2.sqrt());
        let c2 = -self.eps / step_size;
        let mut terms = Vec::new();
        for (i, g) in grads.iter().enumerate() {
            if fused_done[i] {
                continue;
            }
            if let Some((r, s)) = reg.as_mut() {
                // Adds the penalty's gradient into `g` (the same gradient tensor) in place.
                terms.push(r.apply_one(i, *s));
            }
            if !g.defined() {
                continue;
            }
            tch::no_grad(|| {
                // m ← β1·m + (1 − β1)·g; v ← β2·v + (1 − β2)·g².
                let _ = self.m[i].lerp_(g, 1.0 - self.beta1);
                let _ = self.v[i].lerp_(&g.square(), 1.0 - self.beta2);
                let mut d = self.v[i].sqrt();
                let _ = d.g_mul_scalar_(c1);
                let _ = d.g_add_scalar_(c2);
                let _ = self.params[i].addcdiv_(&self.m[i], &d);
            });
        }
        l_fused + sum_terms(&terms)
    }

    /// The moments as named tensors (`m.<var>`, `v.<var>`).
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, n) in self.names.iter().enumerate() {
            out.push((format!("m.{n}"), self.m[i].shallow_clone()));
            out.push((format!("v.{n}"), self.v[i].shallow_clone()));
        }
        out
    }

    /// Restores the moments from named tensors; every variable must be present.
    pub fn load_state(&mut self, tensors: Vec<(String, Tensor)>, step: i64) -> Result<()> {
        let map: HashMap<String, Tensor> = tensors.into_iter().collect();
        for (i, n) in self.names.iter().enumerate() {
            for (slot, key) in [(&mut self.m[i], format!("m.{n}")), (&mut self.v[i], format!("v.{n}"))] {
                let t = map.get(&key).ok_or_else(|| Error::Training(format!("optimiser state lacks '{key}'")))?;
                if t.size() != slot.size() {
                    return Err(Error::Training(format!("optimiser state '{key}' has shape {:?}, expected {:?}", t.size(), slot.size())));
                }
                tch::no_grad(|| slot.copy_(t));
            }
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn first_adam_steps_match_the_closed_form() {
        // With constant gradient g, m̂ = g and v̂ = g² at every step, so each step moves θ by
        // lr·g/(|g| + ε') ≈ lr·sign(g).
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root().var("w", &[2], nn::Init::Const(1.0));
        let mut opt = Adam::new(&vs, 0.1, 0.9, 0.999);
        for k in 1..=3 {
            opt.zero_grad();
            let loss = (&p * Tensor::from_slice(&[2.0f32, -3.0])).sum(Kind::Float);
            loss.backward();
            opt.step();
            let want0 = 1.0 - 0.1 * k as f64;
            let want1 = 1.0 + 0.1 * k as f64;
            assert!((p.double_value(&[0]) - want0).abs() < 1e-5, "{}", p.double_value(&[0]));
            assert!((p.double_value(&[1]) - want1).abs() < 1e-5);
        }
    }

    #[test]
    fn second_step_with_changing_gradient_matches_hand_computation() {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root().var("w", &[1], nn::Init::Const(0.0));
        let mut opt = Adam::new(&vs, 0.01, 0.9, 0.99);
        let grads = [1.0, -2.0];
        for g in grads {
            opt.zero_grad();
            (&p * g).sum(Kind::Float).backward();
            opt.step();
        }
        // Hand: m1 = 0.1, v1 = 0.01; θ1 = -0.01·(0.1/0.1)/(sqrt(0.01/0.01)) = -0.01.
        // m2 = 0.09 - 0.2 = -0.11; v2 = 0.0099 + 0.04 = 0.0499;
        // m̂ = -0.11/0.19, v̂ = 0.0499/0.0199; θ2 = θ1 - 0.01·m̂/(sqrt(v̂) + 1e-8).
        let mh = -0.11 / (1.0 - 0.81);
        let vh: f64 = 0.0499 / (1.0 - 0.9801);
        let want = -0.01 - 0.01 * mh / (vh.sqrt() + 1e-8);
        assert!((p.double_value(&[0]) - want).abs() < 1e-6, "{} vs {want}", p.double_value(&[0]));
    }
}
