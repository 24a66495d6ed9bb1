//! The one named random generator: every random draw of the library comes from a [`SeededRng`].

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// ChaCha8 generator; serialisable so that a run can resume with the exact same draws.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct SeededRng {
    inner: ChaCha8Rng,
}

impl SeededRng {
    /// A generator seeded from a 64-bit seed.
    pub fn new(seed: u64) -> Self {
        SeededRng { inner: ChaCha8Rng::seed_from_u64(seed) }
    }
    /// An independent generator for a named sub-stream (e.g. a scene or a frame), derived
    /// deterministically from `seed` and `stream`, without consuming draws of any other generator.
    pub fn derive(seed: u64, stream: u64) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(stream);
        SeededRng { inner: r }
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.inner.random::<f64>()
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
    /// Uniform integer in [0, n); 0 when n = 0.
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 { 0 } else { self.inner.random_range(0..n) }
    }
    /// A fair coin with probability `p` of true.
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }
    /// Standard normal draw (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
    /// A fresh 64-bit value (for seeding libtorch or child generators).
    pub fn next_u64(&mut self) -> u64 {
        self.inner.random::<u64>()
    }
    /// Fisher–Yates shuffle in place.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }
}

/// Seeds libtorch's global generator (used by weight initialisation) from `seed`.
pub fn seed_torch(seed: u64) {
    tch::manual_seed(seed as i64);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_draws_and_streams_differ() {
        let mut a = SeededRng::new(7);
        let mut b = SeededRng::new(7);
        let xa: Vec<u64> = (0..5).map(|_| a.next_u64()).collect();
        let xb: Vec<u64> = (0..5).map(|_| b.next_u64()).collect();
        assert_eq!(xa, xb);
        let mut c = SeededRng::derive(7, 1);
        let mut d = SeededRng::derive(7, 2);
        assert_ne!(c.next_u64(), d.next_u64());
    }

    #[test]
    fn serde_round_trip_continues_the_sequence() {
        let mut a = SeededRng::new(3);
        a.next_u64();
        let s = serde_json::to_string(&a).unwrap();
        let mut b: SeededRng = serde_json::from_str(&s).unwrap();
        assert_eq!(a.next_u64(), b.next_u64());
    }
}
