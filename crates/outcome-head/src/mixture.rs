//! Latent sampling, the mixture success mean and variance, and the
//! log-likelihoods of the head's outcome model.
//!
//! # Reproducible latent samples
//!
//! The K samples of one decision come from a ChaCha20 stream: the 32-byte
//! key is the little-endian `seed` in bytes 0..8 followed by 24 zero bytes
//! (`rand_chacha::ChaCha20Rng::from_seed`), and the stream id is set with
//! `set_stream(stream)` (the decision node uses the decision `seq`). Standard
//! normals are drawn in pairs by the Box-Muller transform, in f64:
//! `u1 = ((next_u64 >> 11) + 1) / 2^53` (in (0, 1]),
//! `u2 = (next_u64 >> 11) / 2^53` (in [0, 1)),
//! `r = sqrt(-2 ln u1)`, giving `r cos(2 pi u2)` then `r sin(2 pi u2)`, each
//! rounded to f32. They fill `eps` row-major (sample-major, k x d), and
//! `z = mu + exp(logvar / 2) * eps` in f32. The same (seed, stream, mu,
//! logvar, k) therefore gives the same bytes whatever thread runs it, and a
//! replay of any suffix of a log reproduces every decision's samples.

use rand_chacha::ChaCha20Rng;
use rand_core::{Rng, SeedableRng};

use crate::bundle::N_OUTPUTS;
use crate::error::{Error, Result};
use crate::head::{Head, Scratch};

/// The ChaCha20 generator of (seed, stream), as documented in the module.
pub fn rng_for(seed: u64, stream: u64) -> ChaCha20Rng {
    let mut key = [0_u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    let mut rng = ChaCha20Rng::from_seed(key);
    rng.set_stream(stream);
    rng
}

/// Fills `out` with standard normals by the Box-Muller transform.
pub fn standard_normals(rng: &mut ChaCha20Rng, out: &mut [f32]) {
    const SCALE: f64 = 1.0 / (1_u64 << 53) as f64;
    for pair in out.chunks_mut(2) {
        let u1 = ((rng.next_u64() >> 11) + 1) as f64 * SCALE;
        let u2 = (rng.next_u64() >> 11) as f64 * SCALE;
        let r = (-2.0 * u1.ln()).sqrt();
        let theta = std::f64::consts::TAU * u2;
        pair[0] = (r * theta.cos()) as f32;
        if let Some(second) = pair.get_mut(1) {
            *second = (r * theta.sin()) as f32;
        }
    }
}

/// Draws `k` latent samples from N(mu, diag exp(logvar)) into `z`
/// (row-major k x d) with the stream of (seed, stream): the standard normals
/// of [`standard_normals`], then [`scale_normals`].
pub fn sample_latents(mu: &[f32], logvar: &[f32], k: usize, seed: u64, stream: u64, z: &mut [f32]) -> Result<()> {
    check_latent_args(mu, logvar, k, z)?;
    let mut rng = rng_for(seed, stream);
    standard_normals(&mut rng, z);
    scale_checked(mu, logvar, z);
    Ok(())
}

/// Turns the standard normals in `z` (row-major k x d, e.g. drawn ahead by
/// [`standard_normals`] with the stream of (seed, stream)) into samples of
/// N(mu, diag exp(logvar)) in place: the second half of [`sample_latents`],
/// so the same normals give the same bits.
pub fn scale_normals(mu: &[f32], logvar: &[f32], k: usize, z: &mut [f32]) -> Result<()> {
    check_latent_args(mu, logvar, k, z)?;
    scale_checked(mu, logvar, z);
    Ok(())
}

fn check_latent_args(mu: &[f32], logvar: &[f32], k: usize, z: &[f32]) -> Result<()> {
    let d = mu.len();
    if logvar.len() != d {
        return Err(Error::InputShape {
            name: "logvar",
            expected: format!("{d} values (as mu)"),
            found: format!("{} values", logvar.len()),
        });
    }
    if z.len() != k * d {
        return Err(Error::InputShape {
            name: "z",
            expected: format!("{k} x {d} values"),
            found: format!("{} values", z.len()),
        });
    }
    for (name, v) in [("mu", mu), ("logvar", logvar)] {
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFiniteInput { name, index });
        }
    }
    Ok(())
}

/// `z = mu + exp(logvar / 2) * z` row by row (arguments checked).
fn scale_checked(mu: &[f32], logvar: &[f32], z: &mut [f32]) {
    let d = mu.len();
    // sigma once per latent dimension, in blocks of SIGMA_BLOCK (d exponentials, not k x d, and no
    // allocation): the same values, so the same bits.
    const SIGMA_BLOCK: usize = 128;
    let mut sigma = [0.0_f32; SIGMA_BLOCK];
    for j0 in (0..d).step_by(SIGMA_BLOCK) {
        let j1 = d.min(j0 + SIGMA_BLOCK);
        for (s, &lv) in sigma.iter_mut().zip(&logvar[j0..j1]) {
            *s = (0.5 * lv).exp();
        }
        for row in z.chunks_exact_mut(d) {
            for ((zi, &m), &s) in row[j0..j1].iter_mut().zip(&mu[j0..j1]).zip(&sigma) {
                *zi = m + s * *zi;
            }
        }
    }
}

/// Logistic function.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn softplus(x: f64) -> f64 {
    if x > 0.0 { x + (-x).exp().ln_1p() } else { x.exp().ln_1p() }
}

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// log Bern(success; sigmoid(logit)), computed stably.
pub fn log_lik_success(logit: f32, success: bool) -> f64 {
    let l = logit as f64;
    if success { -softplus(-l) } else { -softplus(l) }
}

/// log N(margin; mean, exp(log_std)^2).
pub fn log_lik_margin(mean: f32, log_std: f32, margin: f32) -> f64 {
    let u = (margin as f64 - mean as f64) / (log_std as f64).exp();
    -HALF_LN_2PI - log_std as f64 - 0.5 * u * u
}

/// log ZILN(slip; pi, nu, rho^2): `zero_logit` is the logit of P[slip = 0];
/// a positive slip has log-normal density with log-mean `log_mean` and
/// log-standard-deviation `log_std` (of log slip). Slip must be >= 0.
pub fn log_lik_slip(zero_logit: f32, log_mean: f32, log_std: f32, slip: f32) -> f64 {
    if slip <= 0.0 {
        return log_lik_success(zero_logit, true);
    }
    let ls = (slip as f64).ln();
    let u = (ls - log_mean as f64) / (log_std as f64).exp();
    log_lik_success(zero_logit, false) - ls - HALF_LN_2PI - log_std as f64 - 0.5 * u * u
}

/// One observed outcome y = (success, margin, slip) (Eq. outcome).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Lift success.
    pub success: bool,
    /// Wrench-space stability margin.
    pub margin: f32,
    /// Post-lift slip magnitude (>= 0).
    pub slip: f32,
}

/// Per-factor log-likelihoods of one outcome under one row of head outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogLik {
    /// Bernoulli success term.
    pub success: f64,
    /// Gaussian margin term.
    pub margin: f64,
    /// Zero-inflated log-normal slip term.
    pub slip: f64,
}

impl LogLik {
    /// Evaluates Eq. headfactor factor by factor on one row of 6 outputs.
    pub fn of(row: &[f32], y: Outcome) -> Self {
        Self {
            success: log_lik_success(row[0], y.success),
            margin: log_lik_margin(row[1], row[2], y.margin),
            slip: log_lik_slip(row[3], row[4], row[5], y.slip),
        }
    }

    /// [`LogLik::of`] for each row of 6 outputs and its outcome, in order.
    ///
    /// # Errors
    /// [`Error::InputShape`] unless `outputs` holds 6 values per outcome.
    pub fn of_rows(outputs: &[f32], outcomes: &[Outcome]) -> Result<Vec<Self>> {
        if outputs.len() != N_OUTPUTS * outcomes.len() {
            return Err(Error::InputShape {
                name: "outputs",
                expected: format!("{} values ({N_OUTPUTS} per outcome)", N_OUTPUTS * outcomes.len()),
                found: format!("{} values", outputs.len()),
            });
        }
        Ok(outputs.chunks_exact(N_OUTPUTS).zip(outcomes).map(|(row, &y)| Self::of(row, y)).collect())
    }

    /// log p(y | z, a), the sum of the three factors.
    pub fn total(&self) -> f64 {
        self.success + self.margin + self.slip
    }
}

/// The marginal estimator `D_marg = -log (1/K) sum_k p_k` from the K
/// per-sample log-likelihoods, by log-sum-exp (Eq. estimators).
pub fn d_marg(log_p: &[f64]) -> f64 {
    let max = log_p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return -max;
    }
    let sum: f64 = log_p.iter().map(|l| (l - max).exp()).sum();
    -(max + sum.ln() - (log_p.len() as f64).ln())
}

/// The posterior estimator `D_post = (1/K) sum_k -log p_k` (Eq. estimators);
/// by Jensen it is never below [`d_marg`] of the same values.
pub fn d_post(log_p: &[f64]) -> f64 {
    -log_p.iter().sum::<f64>() / log_p.len() as f64
}

/// Mixture success mean s and variance v per action from head outputs
/// (k x n_a x 6, sample-major), Eqs. smean and svar: `s = (1/K) sum_k p_k`,
/// `v = (1/K) sum_k (p_k - s)^2` with `p_k = sigmoid(logit_k)` and the
/// maximum-likelihood divisor K (not K - 1).
pub fn success_moments(outputs: &[f32], k: usize, n_a: usize, s: &mut [f32], v: &mut [f32]) {
    for j in 0..n_a {
        let p = |kk: usize| sigmoid(outputs[(kk * n_a + j) * N_OUTPUTS]) as f64;
        let mean = (0..k).map(p).sum::<f64>() / k as f64;
        let var = (0..k).map(|kk| (p(kk) - mean).powi(2)).sum::<f64>() / k as f64;
        s[j] = mean as f32;
        v[j] = var as f32;
    }
}

/// Everything one mixture evaluation produces.
#[derive(Debug, Clone, Default)]
pub struct Mixture {
    /// Latent samples, k x d.
    pub z: Vec<f32>,
    /// Head outputs, k x n_a x 6.
    pub outputs: Vec<f32>,
    /// Mixture success mean per action.
    pub s: Vec<f32>,
    /// Mixture success variance per action (divisor K).
    pub v: Vec<f32>,
}

impl Head {
    /// Samples `k` latents from (mu, logvar) with the stream of
    /// (seed, stream), runs the head on every candidate, and returns s and v.
    #[allow(clippy::too_many_arguments)]
    pub fn mixture_into(
        &self,
        mu: &[f32],
        logvar: &[f32],
        actions: &[f32],
        k: usize,
        seed: u64,
        stream: u64,
        mix: &mut Mixture,
        scratch: &mut Scratch,
    ) -> Result<()> {
        let d = self.latent_dim();
        if mu.len() != d {
            return Err(Error::InputShape {
                name: "mu",
                expected: format!("{d} values (latent_dim)"),
                found: format!("{} values", mu.len()),
            });
        }
        if k == 0 {
            return Err(Error::InputShape { name: "k", expected: "at least 1 sample".into(), found: "0".into() });
        }
        let a_dim = self.spec().action_dim;
        if !actions.len().is_multiple_of(a_dim) {
            return Err(Error::InputShape {
                name: "actions",
                expected: format!("a multiple of {a_dim} values"),
                found: format!("{} values", actions.len()),
            });
        }
        let n_a = actions.len() / a_dim;
        mix.z.resize(k * d, 0.0);
        sample_latents(mu, logvar, k, seed, stream, &mut mix.z)?;
        mix.outputs.resize(k * n_a * N_OUTPUTS, 0.0);
        self.forward(&mix.z, k, actions, n_a, &mut mix.outputs, scratch)?;
        mix.s.resize(n_a, 0.0);
        mix.v.resize(n_a, 0.0);
        success_moments(&mix.outputs, k, n_a, &mut mix.s, &mut mix.v);
        Ok(())
    }

    /// [`Head::mixture_into`] with fresh buffers.
    pub fn mixture(
        &self,
        mu: &[f32],
        logvar: &[f32],
        actions: &[f32],
        k: usize,
        seed: u64,
        stream: u64,
    ) -> Result<Mixture> {
        let mut mix = Mixture::default();
        self.mixture_into(mu, logvar, actions, k, seed, stream, &mut mix, &mut Scratch::default())?;
        Ok(mix)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_lik_of_rows_is_of_each_row() {
        let outputs: Vec<f32> = (0..2 * N_OUTPUTS).map(|i| 0.1 * i as f32 - 0.3).collect();
        let ys =
            [Outcome { success: true, margin: 0.2, slip: 0.0 }, Outcome { success: false, margin: -0.1, slip: 0.01 }];
        let rows = LogLik::of_rows(&outputs, &ys).unwrap();
        assert_eq!(rows, vec![LogLik::of(&outputs[..N_OUTPUTS], ys[0]), LogLik::of(&outputs[N_OUTPUTS..], ys[1])]);
        let e = LogLik::of_rows(&outputs[1..], &ys).unwrap_err();
        assert!(matches!(e, Error::InputShape { name: "outputs", .. }), "{e}");
    }

    /// Named regression `variance_divisor_k` (docs/contracts.md); paper "Decision Rule", Eq. svar: v is
    /// the maximum-likelihood variance with divisor K. Bessel's K/(K-1) would
    /// inflate it by 14% at K = 8 and change how often the node senses.
    #[test]
    fn variance_divisor_k() {
        // K = 8 samples of one action: logits 0 (p = 0.5) four times and
        // ln 3 (p = 0.75) four times: s = 0.625, v = 0.015625 exactly with
        // divisor K; divisor K - 1 would give 0.017857.
        let mut out = vec![0.0_f32; 8 * N_OUTPUTS];
        for kk in 4..8 {
            out[kk * N_OUTPUTS] = 3.0_f32.ln();
        }
        let (mut s, mut v) = ([0.0], [0.0]);
        success_moments(&out, 8, 1, &mut s, &mut v);
        assert!((s[0] - 0.625).abs() < 1e-7);
        assert!((v[0] - 0.015_625).abs() < 1e-7, "v = {}", v[0]);
        assert!((v[0] - 0.125_f32 * 0.125 * 8.0 / 7.0).abs() > 2e-3);
    }

    #[test]
    fn normals_are_reproducible_and_stream_dependent() {
        let draw = |seed, stream| {
            let mut v = vec![0.0_f32; 9];
            standard_normals(&mut rng_for(seed, stream), &mut v);
            v
        };
        assert_eq!(draw(7, 3), draw(7, 3));
        assert_ne!(draw(7, 3), draw(7, 4));
        assert_ne!(draw(7, 3), draw(8, 3));
        // Moments over many draws.
        let mut big = vec![0.0_f32; 200_000];
        standard_normals(&mut rng_for(1, 0), &mut big);
        let m = big.iter().map(|&x| x as f64).sum::<f64>() / big.len() as f64;
        let var = big.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / big.len() as f64;
        assert!(m.abs() < 0.01, "mean {m}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
    }

    #[test]
    fn d_marg_closed_forms() {
        // Equal likelihoods: D_marg = D_post = -log p.
        let lp = [(0.3_f64).ln(); 8];
        assert!((d_marg(&lp) + 0.3_f64.ln()).abs() < 1e-12);
        // p = (0.9, 0.1): D_marg = -log 0.5, D_post = -(ln .9 + ln .1)/2.
        let lp = [0.9_f64.ln(), 0.1_f64.ln()];
        assert!((d_marg(&lp) - 2.0_f64.ln()).abs() < 1e-12);
        assert!(d_post(&lp) > d_marg(&lp));
        // Far-apart logs do not underflow.
        let lp = [-1000.0, -1001.0];
        let expect = -(-1000.0 + (1.0 + (-1.0_f64).exp()).ln() - 2.0_f64.ln());
        assert!((d_marg(&lp) - expect).abs() < 1e-9);
    }

    #[test]
    fn log_likelihood_closed_forms() {
        assert!((log_lik_success(0.0, true) - 0.5_f64.ln()).abs() < 1e-12);
        assert!((log_lik_success(50.0, false) + 50.0).abs() < 1e-9);
        // Standard normal at 0.
        assert!((log_lik_margin(0.0, 0.0, 0.0) + HALF_LN_2PI).abs() < 1e-12);
        // Zero slip: log P[slip = 0] = log sigmoid(zero_logit).
        assert!((log_lik_slip(0.0, 3.0, 1.0, 0.0) - 0.5_f64.ln()).abs() < 1e-12);
        // Positive slip: log(1 - pi) + lognormal(1; 0, 1) = ln .5 - HALF_LN_2PI.
        assert!((log_lik_slip(0.0, 0.0, 0.0, 1.0) - (0.5_f64.ln() - HALF_LN_2PI)).abs() < 1e-12);
    }
}
