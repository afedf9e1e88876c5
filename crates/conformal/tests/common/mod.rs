//! Test helpers: a fast seeded generator and exchangeable scene simulators.
#![allow(dead_code)]

/// SplitMix64 (Steele, Lea, Flood 2014): fast, seeded, good enough for
/// Monte-Carlo tests. The library's own randomisation uses ChaCha8.
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1_u64 << 53) as f64)
    }

    pub fn bernoulli(&mut self, p: f64) -> u8 {
        u8::from(self.uniform() < p)
    }
}

/// Exchangeable scenes with a scene effect: scene difficulty u ~ U(0,1),
/// candidate quality v ~ U(0,1), true success probability p = (u + v)/2, a
/// calibrated predictor s = p, label ~ Bernoulli(p). Row-major `(S, n_cand)`.
pub fn simulate_scenes(rng: &mut SplitMix64, n_scenes: usize, n_cand: usize) -> (Vec<f64>, Vec<u8>) {
    let mut s = Vec::with_capacity(n_scenes * n_cand);
    let mut y = Vec::with_capacity(n_scenes * n_cand);
    for _ in 0..n_scenes {
        let u = rng.uniform();
        for _ in 0..n_cand {
            let p = 0.5 * (u + rng.uniform());
            s.push(p);
            y.push(rng.bernoulli(p));
        }
    }
    (s, y)
}

/// A predictor that is miscalibrated (overconfident) yet exchangeable:
/// s = clamp(p + 0.3 (w - 0.5)), w ~ U(0,1).
pub fn simulate_noisy_scenes(rng: &mut SplitMix64, n_scenes: usize, n_cand: usize) -> (Vec<f64>, Vec<u8>) {
    let mut s = Vec::with_capacity(n_scenes * n_cand);
    let mut y = Vec::with_capacity(n_scenes * n_cand);
    for _ in 0..n_scenes {
        let u = rng.uniform();
        for _ in 0..n_cand {
            let p = 0.5 * (u + rng.uniform());
            s.push((p + 0.3 * (rng.uniform() - 0.5)).clamp(0.0, 1.0));
            y.push(rng.bernoulli(p));
        }
    }
    (s, y)
}
