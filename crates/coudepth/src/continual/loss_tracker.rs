//! The soft task boundary: a running Gaussian of the self-supervised loss and the squared
//! Mahalanobis distance of each new loss from it (METHOD.md §3.1).

use serde::{Deserialize, Serialize};

/// The tracker's statistics (μ, σ²) when nothing better is known (METHOD.md §3.1: 0.7 / 0.7).
pub const DEFAULT_INIT: (f64, f64) = (0.7, 0.7);

/// Running mean/variance of the loss with rate α.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossTracker {
    /// μ.
    pub mean: f64,
    /// σ².
    pub var: f64,
    /// α_L (paper: 0.1).
    pub alpha: f64,
    /// Update σ² with the old mean (the authors' code) instead of the new one (the paper).
    pub old_mean_variance: bool,
    /// Floor of σ² in the distance, so that D_t stays finite.
    pub min_var: f64,
}

impl LossTracker {
    /// A tracker starting from (μ, σ²).
    pub fn new(mean: f64, var: f64, alpha: f64, old_mean_variance: bool) -> Self {
        LossTracker { mean, var, alpha, old_mean_variance, min_var: 1e-8 }
    }

    /// D_t = (L − μ)² / σ² with the current (pre-update) statistics.
    pub fn distance(&self, loss: f64) -> f64 {
        if !loss.is_finite() {
            return f64::INFINITY;
        }
        (loss - self.mean).powi(2) / self.var.max(self.min_var)
    }

    /// μ ← μ + α(L − μ); σ² ← σ² + α((L − μ')² − σ²) with μ' the new (or, as an option, old)
    /// mean. A non-finite loss leaves the state untouched and returns false.
    pub fn update(&mut self, loss: f64) -> bool {
        if !loss.is_finite() {
            return false;
        }
        let old = self.mean;
        self.mean = old + self.alpha * (loss - old);
        let m = if self.old_mean_variance { old } else { self.mean };
        self.var += self.alpha * ((loss - m).powi(2) - self.var);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_update_by_hand() {
        // μ = 0.7, σ² = 0.7, L = 1.7, α = 0.1: D = 1/0.7; μ' = 0.8; σ²' = 0.7 + 0.1(0.81 − 0.7).
        let mut t = LossTracker::new(0.7, 0.7, 0.1, false);
        assert!((t.distance(1.7) - 1.0 / 0.7).abs() < 1e-12);
        t.update(1.7);
        assert!((t.mean - 0.8).abs() < 1e-12);
        assert!((t.var - (0.7 + 0.1 * (0.81 - 0.7))).abs() < 1e-12);
        // The old-mean variant uses (1.7 − 0.7)² = 1.
        let mut o = LossTracker::new(0.7, 0.7, 0.1, true);
        o.update(1.7);
        assert!((o.var - (0.7 + 0.1 * (1.0 - 0.7))).abs() < 1e-12);
    }

    #[test]
    fn a_step_in_the_loss_sequence_crosses_one_exactly_when_it_should() {
        // Converge on a stationary loss 0.2 ± 0.01 (alternating): σ² settles near 1e-4.
        let mut t = LossTracker::new(0.2, 1e-4, 0.1, false);
        for i in 0..200 {
            let l = if i % 2 == 0 { 0.21 } else { 0.19 };
            assert!(t.distance(l) <= 1.5, "stationary loss flagged at {i}");
            t.update(l);
        }
        let (mu, var) = (t.mean, t.var);
        // A loss exactly one standard deviation away gives D = 1; just beyond, D > 1.
        let sd = var.sqrt();
        assert!((t.distance(mu + sd) - 1.0).abs() < 1e-9);
        assert!(t.distance(mu + 1.01 * sd) > 1.0 && t.distance(mu + 0.99 * sd) < 1.0);
        // A jump to a new domain's loss 0.5 is far beyond: D ≫ 1, and it decays as the tracker adapts.
        let d0 = t.distance(0.5);
        assert!(d0 > 100.0);
        for _ in 0..60 {
            t.update(0.5);
        }
        assert!(t.distance(0.5) < 1.0);
    }

    #[test]
    fn non_finite_losses_never_touch_the_state() {
        let mut t = LossTracker::new(0.3, 0.01, 0.1, false);
        let before = t.clone();
        assert!(!t.update(f64::NAN));
        assert!(!t.update(f64::INFINITY));
        assert_eq!(t, before);
        assert_eq!(t.distance(f64::NAN), f64::INFINITY);
        // σ² floored: a zero variance still gives a finite distance.
        let z = LossTracker::new(0.3, 0.0, 0.1, false);
        assert!(z.distance(0.4).is_finite());
    }
}
