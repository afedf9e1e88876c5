//! Probe assimilation (paper, "Test-time adaptation", Eqs. bayes and tta).
//!
//! After a probe `a_p` with observed outcome `y_p`, the latent belief
//! `q' = N(mu', diag exp(logvar'))`, initialised at the encoder's
//! `q0 = q_theta(. | o)`, takes a few projected gradient steps on
//!
//! ```text
//! L(mu', logvar') = E_{z ~ q'}[-log p_psi(y_p | z, a_p)] + lambda KL(q' || q0)
//! ```
//!
//! with the expectation estimated by reparameterised samples
//! `z = mu' + exp(logvar'/2) * eps` and a hard trust region
//! `||mu' - mu|| <= delta` (a projection after every step). Each step's
//! length on mu' and on logvar' is capped at delta: a step longer than the
//! trust region cannot be taken anyway, and a sharp head (a margin scale of
//! 1e-3, say) otherwise throws logvar' out of range in one step and the next
//! objective overflows. An update that still leaves the finite range is
//! refused with [`Error::ProbeDiverged`] rather than returned. The gradient
//! flows through the samples, so the variance moves too: evaluating the head
//! at `mu'` alone would make `dL/dlogvar'` zero apart from the KL term
//! (named regression `tta_grad_through_samples`). `lambda = 1` is the default
//! and the only value that recovers the generalised Bayes update
//! `q' ~ q0 p(y_p | z, a_p)`; `lambda` is not a trust region (Prop. tta).
//!
//! The gradient of the head with respect to z is written out in reverse mode
//! here (no autodiff framework) and checked against torch autograd in the
//! Python tests. Noise comes from the ChaCha20 stream of (seed, stream)
//! (see [`crate::mixture`]), `samples x d` fresh normals per step, so an
//! update is reproducible bit for bit.

use crate::error::{Error, Result};
use crate::head::Head;
use crate::kernels;
use crate::mixture::{LogLik, Outcome, rng_for, sigmoid, standard_normals};

/// A likelihood `p(y_p | z)` of one observed probe outcome, as a function of z.
pub trait ProbeLikelihood {
    /// Latent dimension d.
    fn latent_dim(&self) -> usize;
    /// For `m` latents `z` (row-major m x d), writes `-log p(y_p | z_i)` to
    /// `nll[i]` and its gradient with respect to `z_i` to row i of `grad`.
    fn nll_grad(&self, z: &[f32], m: usize, nll: &mut [f64], grad: &mut [f32]);
}

/// A diagonal Gaussian belief over the latent.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    /// Mean, d values.
    pub mu: Vec<f32>,
    /// Log-variance, d values.
    pub logvar: Vec<f32>,
}

impl Gaussian {
    fn check(&self, d: usize, what: &'static str) -> Result<()> {
        if self.mu.len() != d || self.logvar.len() != d {
            return Err(Error::InputShape {
                name: what,
                expected: format!("mu and logvar of {d} values"),
                found: format!("{} and {}", self.mu.len(), self.logvar.len()),
            });
        }
        for v in [&self.mu, &self.logvar] {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFiniteInput { name: what, index });
            }
        }
        Ok(())
    }

    /// KL(self || other) between diagonal Gaussians.
    pub fn kl_to(&self, other: &Gaussian) -> f64 {
        let mut kl = 0.0;
        for j in 0..self.mu.len() {
            let (m1, l1) = (self.mu[j] as f64, self.logvar[j] as f64);
            let (m0, l0) = (other.mu[j] as f64, other.logvar[j] as f64);
            kl += 0.5 * ((l1 - l0).exp() + (m1 - m0).powi(2) / l0.exp() - 1.0 - (l1 - l0));
        }
        kl
    }
}

/// Settings of one probe update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TtaConfig {
    /// Number of projected gradient steps.
    pub steps: usize,
    /// Reparameterised samples per step.
    pub samples: usize,
    /// Step size of the gradient steps on (mu', logvar').
    pub step_size: f32,
    /// Trust-region radius delta on ||mu' - mu|| (may be infinite).
    pub trust_radius: f32,
    /// KL weight lambda; 1 recovers the generalised Bayes update.
    pub lambda: f32,
}

impl Default for TtaConfig {
    fn default() -> Self {
        Self { steps: 5, samples: 16, step_size: 0.05, trust_radius: 0.5, lambda: 1.0 }
    }
}

impl TtaConfig {
    fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, message: &str| Error::InvalidArgument { name, message: message.into() };
        if self.steps == 0 {
            return Err(bad("steps", "must be at least 1"));
        }
        if self.samples == 0 {
            return Err(bad("samples", "must be at least 1"));
        }
        if !(self.step_size.is_finite() && self.step_size > 0.0) {
            return Err(bad("step_size", "must be finite and positive"));
        }
        if self.trust_radius.is_nan() || self.trust_radius <= 0.0 {
            return Err(bad("trust_radius", "must be positive (infinity disables it)"));
        }
        if !(self.lambda.is_finite() && self.lambda > 0.0) {
            return Err(bad("lambda", "must be finite and positive"));
        }
        Ok(())
    }
}

/// The objective and its gradient at one set of noise draws.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectiveGrad {
    /// Monte-Carlo estimate of the objective.
    pub loss: f64,
    /// d loss / d mu'.
    pub grad_mu: Vec<f32>,
    /// d loss / d logvar'.
    pub grad_logvar: Vec<f32>,
}

/// The objective of Eq. tta and its gradient at `q` for the noise `eps`
/// (row-major `m x d`), with `z_i = mu' + exp(logvar'/2) * eps_i`.
pub fn objective_grad(
    lik: &dyn ProbeLikelihood,
    prior: &Gaussian,
    q: &Gaussian,
    eps: &[f32],
    lambda: f32,
) -> Result<ObjectiveGrad> {
    let d = lik.latent_dim();
    prior.check(d, "prior")?;
    q.check(d, "q")?;
    if d == 0 || eps.is_empty() || !eps.len().is_multiple_of(d) {
        return Err(Error::InputShape {
            name: "eps",
            expected: format!("a positive multiple of {d} values"),
            found: format!("{} values", eps.len()),
        });
    }
    let m = eps.len() / d;
    let std: Vec<f32> = q.logvar.iter().map(|&l| (0.5 * l).exp()).collect();
    let mut z = vec![0.0_f32; m * d];
    for (zr, er) in z.chunks_exact_mut(d).zip(eps.chunks_exact(d)) {
        for j in 0..d {
            zr[j] = q.mu[j] + std[j] * er[j];
        }
    }
    let mut nll = vec![0.0_f64; m];
    let mut gz = vec![0.0_f32; m * d];
    lik.nll_grad(&z, m, &mut nll, &mut gz);
    let lam = lambda as f64;
    let mut grad_mu = vec![0.0_f64; d];
    let mut grad_logvar = vec![0.0_f64; d];
    for (gr, er) in gz.chunks_exact(d).zip(eps.chunks_exact(d)) {
        for j in 0..d {
            grad_mu[j] += gr[j] as f64;
            grad_logvar[j] += gr[j] as f64 * er[j] as f64 * 0.5 * std[j] as f64;
        }
    }
    let inv_m = 1.0 / m as f64;
    for j in 0..d {
        let prior_var = (prior.logvar[j] as f64).exp();
        grad_mu[j] = grad_mu[j] * inv_m + lam * (q.mu[j] as f64 - prior.mu[j] as f64) / prior_var;
        grad_logvar[j] =
            grad_logvar[j] * inv_m + lam * 0.5 * ((q.logvar[j] as f64 - prior.logvar[j] as f64).exp() - 1.0);
    }
    let loss = nll.iter().sum::<f64>() * inv_m + lam * q.kl_to(prior);
    Ok(ObjectiveGrad {
        loss,
        grad_mu: grad_mu.into_iter().map(|g| g as f32).collect(),
        grad_logvar: grad_logvar.into_iter().map(|g| g as f32).collect(),
    })
}

/// The outcome of one probe update.
#[derive(Debug, Clone, PartialEq)]
pub struct Assimilation {
    /// The updated belief q'.
    pub posterior: Gaussian,
    /// The objective at each step, before that step's update.
    pub losses: Vec<f64>,
    /// ||mu' - mu|| after the last step (at most the trust radius).
    pub mean_shift: f64,
}

/// Runs [`TtaConfig::steps`] projected gradient steps from the prior.
pub fn assimilate(
    lik: &dyn ProbeLikelihood,
    prior: &Gaussian,
    cfg: &TtaConfig,
    seed: u64,
    stream: u64,
) -> Result<Assimilation> {
    cfg.validate()?;
    let d = lik.latent_dim();
    prior.check(d, "prior")?;
    let mut q = prior.clone();
    let mut rng = rng_for(seed, stream);
    let mut eps = vec![0.0_f32; cfg.samples * d];
    let mut losses = Vec::with_capacity(cfg.steps);
    for step in 0..cfg.steps {
        standard_normals(&mut rng, &mut eps);
        let g = objective_grad(lik, prior, &q, &eps, cfg.lambda)?;
        losses.push(g.loss);
        let eta_mu = capped_step(&g.grad_mu, cfg.step_size, cfg.trust_radius);
        let eta_lv = capped_step(&g.grad_logvar, cfg.step_size, cfg.trust_radius);
        for j in 0..d {
            q.mu[j] -= eta_mu * g.grad_mu[j];
            q.logvar[j] -= eta_lv * g.grad_logvar[j];
        }
        project(&mut q.mu, &prior.mu, cfg.trust_radius);
        if !(q.mu.iter().chain(&q.logvar).all(|x| x.is_finite()) && g.loss.is_finite()) {
            return Err(Error::ProbeDiverged { step, loss: g.loss });
        }
    }
    let mean_shift = shift(&q.mu, &prior.mu);
    Ok(Assimilation { posterior: q, losses, mean_shift })
}

/// The step size for gradient `g`: `eta`, or less so that `eta * ||g||` is at
/// most `cap` (no cap when `cap` is infinite).
fn capped_step(g: &[f32], eta: f32, cap: f32) -> f32 {
    let norm = g.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
    if cap.is_finite() && eta as f64 * norm > cap as f64 { (cap as f64 / norm) as f32 } else { eta }
}

fn shift(mu: &[f32], mu0: &[f32]) -> f64 {
    mu.iter().zip(mu0).map(|(&a, &b)| (a as f64 - b as f64).powi(2)).sum::<f64>().sqrt()
}

/// Projects `mu` onto the ball of radius `radius` around `mu0`.
fn project(mu: &mut [f32], mu0: &[f32], radius: f32) {
    let r = shift(mu, mu0);
    if r > radius as f64 {
        let scale = radius as f64 / r;
        for (m, &m0) in mu.iter_mut().zip(mu0) {
            *m = (m0 as f64 + (*m as f64 - m0 as f64) * scale) as f32;
        }
    }
}

/// d(-log p(y | out)) / d out for one row of the six head outputs.
fn nll_output_grad(row: &[f32], y: Outcome) -> [f64; 6] {
    let mut g = [0.0_f64; 6];
    let f = row[0];
    g[0] = sigmoid(f) as f64 - if y.success { 1.0 } else { 0.0 };
    let inv = (-(row[2] as f64)).exp();
    let u = (y.margin as f64 - row[1] as f64) * inv;
    g[1] = -u * inv;
    g[2] = 1.0 - u * u;
    if y.slip <= 0.0 {
        g[3] = sigmoid(row[3]) as f64 - 1.0;
    } else {
        g[3] = sigmoid(row[3]) as f64;
        let inv = (-(row[5] as f64)).exp();
        let v = ((y.slip as f64).ln() - row[4] as f64) * inv;
        g[4] = -v * inv;
        g[5] = 1.0 - v * v;
    }
    g
}

/// The head's likelihood of one probe: action `a_p`, observed outcome `y_p`.
#[derive(Debug, Clone)]
pub struct HeadProbe<'a> {
    head: &'a Head,
    outcome: Outcome,
    /// Action embedding e(a_p), computed once.
    emb: Vec<f32>,
}

impl<'a> HeadProbe<'a> {
    /// Prepares the probe likelihood of `outcome` after executing `action`.
    pub fn new(head: &'a Head, action: &[f32], outcome: Outcome) -> Result<Self> {
        let a_dim = head.spec().action_dim;
        if action.len() != a_dim {
            return Err(Error::InputShape {
                name: "action",
                expected: format!("{a_dim} values"),
                found: format!("{} values", action.len()),
            });
        }
        if let Some(index) = action.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFiniteInput { name: "action", index });
        }
        if !(outcome.margin.is_finite() && outcome.slip.is_finite() && outcome.slip >= 0.0) {
            return Err(Error::InvalidArgument {
                name: "outcome",
                message: format!("margin must be finite and slip finite and >= 0, got {outcome:?}"),
            });
        }
        // The features do not depend on z: the chart only changes this input,
        // not the reverse pass below.
        head.check_gripper()?;
        let mut x = vec![0.0; head.spec().input_dim()];
        head.normalised_features(action, 1, &mut x);
        for layer in &head.action {
            let mut y = vec![0.0; layer.n_out];
            layer.apply(&x, 1, &mut y, true);
            x = y;
        }
        Ok(Self { head, outcome, emb: x })
    }
}

impl ProbeLikelihood for HeadProbe<'_> {
    fn latent_dim(&self) -> usize {
        self.head.latent_dim()
    }

    fn nll_grad(&self, z: &[f32], m: usize, nll: &mut [f64], grad: &mut [f32]) {
        let h = self.head;
        let width = h.gamma.n_out;
        // Forward: the head's own FiLM and trunk (Head::forward's code, so the
        // probe likelihood is the model the node scores with, bit for bit),
        // keeping each trunk layer's pre-activation.
        let w = h.trunk.iter().map(|l| l.n_out).max().unwrap_or(0).max(width);
        let (mut gamma, mut beta) = (crate::aligned::Aligned::default(), crate::aligned::Aligned::default());
        let (mut act, mut spare) = (vec![0.0; m * w], vec![0.0; m * w]);
        h.film_rows(z, m, &self.emb, 1, &mut gamma, &mut beta, &mut act);
        let mut pre = Vec::with_capacity(h.trunk.len());
        let mut out = vec![0.0; m * 6];
        h.trunk_rows(&mut act, &mut spare, m, &mut out, Some(&mut pre), None);

        // Reverse mode.
        let mut g_out = vec![0.0_f32; m * 6];
        for i in 0..m {
            let row = &out[i * 6..i * 6 + 6];
            nll[i] = -LogLik::of(row, self.outcome).total();
            for (dst, g) in g_out[i * 6..i * 6 + 6].iter_mut().zip(nll_output_grad(row, self.outcome)) {
                *dst = g as f32;
            }
        }
        let mut g_act = vec![0.0; m * h.out.n_in];
        h.out.backward(&g_out, m, &mut g_act);
        for (layer, u) in h.trunk.iter().zip(&pre).rev() {
            kernels::silu_backward(h.isa(), &mut g_act, u);
            let mut g_in = vec![0.0; m * layer.n_in];
            layer.backward(&g_act, m, &mut g_in);
            g_act = g_in;
        }
        // h0 = gamma * e + beta: d/dgamma = g * e, d/dbeta = g.
        let g_beta = g_act;
        let mut g_gamma = g_beta.clone();
        for row in g_gamma.chunks_exact_mut(width) {
            for c in 0..width {
                row[c] *= self.emb[c];
            }
        }
        let d = h.latent_dim();
        let mut tmp = vec![0.0; m * d];
        h.gamma.backward(&g_gamma, m, &mut grad[..m * d]);
        h.beta.backward(&g_beta, m, &mut tmp);
        for (g, t) in grad[..m * d].iter_mut().zip(&tmp) {
            *g += t;
        }
    }
}

impl Head {
    /// Probe assimilation (Eq. tta) of `outcome` observed after `action`,
    /// from the prior `prior` (the encoder's q_theta(. | o)).
    pub fn assimilate_probe(
        &self,
        prior: &Gaussian,
        action: &[f32],
        outcome: Outcome,
        cfg: &TtaConfig,
        seed: u64,
        stream: u64,
    ) -> Result<Assimilation> {
        assimilate(&HeadProbe::new(self, action, outcome)?, prior, cfg, seed, stream)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A conjugate toy likelihood: y ~ N(z_0, tau^2) on the first coordinate.
    struct GaussianLik {
        d: usize,
        y: f64,
        tau: f64,
    }

    impl ProbeLikelihood for GaussianLik {
        fn latent_dim(&self) -> usize {
            self.d
        }
        fn nll_grad(&self, z: &[f32], m: usize, nll: &mut [f64], grad: &mut [f32]) {
            for i in 0..m {
                let r = (z[i * self.d] as f64 - self.y) / self.tau;
                nll[i] = 0.5 * r * r + self.tau.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln();
                for j in 0..self.d {
                    grad[i * self.d + j] = 0.0;
                }
                grad[i * self.d] = (r / self.tau) as f32;
            }
        }
    }

    fn run_to_convergence(lambda: f32) -> Gaussian {
        let lik = GaussianLik { d: 2, y: 2.0, tau: 0.5 };
        let prior = Gaussian { mu: vec![0.0, 0.3], logvar: vec![0.0, -1.0] };
        let cfg = TtaConfig { steps: 4000, samples: 64, step_size: 0.05, trust_radius: f32::INFINITY, lambda };
        let res = assimilate(&lik, &prior, &cfg, 5, 0).unwrap();
        // Average the last iterates to remove Monte-Carlo jitter.
        let mut q = res.posterior;
        let extra = TtaConfig { steps: 1, ..cfg };
        let (mut mu, mut lv) = (0.0, 0.0);
        for s in 0..200 {
            q = assimilate_from(&lik, &prior, &q, &extra, 6, s);
            mu += q.mu[0] as f64;
            lv += q.logvar[0] as f64;
        }
        Gaussian { mu: vec![(mu / 200.0) as f32, q.mu[1]], logvar: vec![(lv / 200.0) as f32, q.logvar[1]] }
    }

    fn assimilate_from(
        lik: &GaussianLik,
        prior: &Gaussian,
        q: &Gaussian,
        cfg: &TtaConfig,
        seed: u64,
        stream: u64,
    ) -> Gaussian {
        let mut eps = vec![0.0; cfg.samples * lik.d];
        standard_normals(&mut rng_for(seed, stream), &mut eps);
        let g = objective_grad(lik, prior, q, &eps, cfg.lambda).unwrap();
        let mut q = q.clone();
        for j in 0..lik.d {
            q.mu[j] -= cfg.step_size * g.grad_mu[j];
            q.logvar[j] -= cfg.step_size * g.grad_logvar[j];
        }
        q
    }

    /// Named regression `tta_lambda_one_is_bayes` (docs/contracts.md); paper Prop. tta (fixed point of
    /// the variational update): the minimiser of E_q[-log p] + lambda KL(q||q0)
    /// is q0 p^(1/lambda). On a Gaussian prior N(0, 1) and likelihood
    /// N(y = 2; z, 0.25), lambda = 1 gives the Bayes posterior (precision
    /// 1 + 4 = 5, mean 8/5), lambda = 0.1 the likelihood to the tenth power
    /// (precision 1 + 40 = 41, mean 80/41).
    #[test]
    fn tta_lambda_one_is_bayes() {
        let bayes = run_to_convergence(1.0);
        assert!((bayes.mu[0] as f64 - 1.6).abs() < 0.02, "mu {}", bayes.mu[0]);
        assert!(((bayes.logvar[0] as f64).exp() - 0.2).abs() < 0.01, "var {}", (bayes.logvar[0] as f64).exp());
        let tempered = run_to_convergence(0.1);
        assert!((tempered.mu[0] as f64 - 80.0 / 41.0).abs() < 0.02, "mu {}", tempered.mu[0]);
        assert!(((tempered.logvar[0] as f64).exp() - 1.0 / 41.0).abs() < 0.004);
        // The unobserved coordinate stays at its prior.
        assert!((bayes.mu[1] - 0.3).abs() < 1e-4 && (bayes.logvar[1] + 1.0).abs() < 1e-4);
    }

    /// Named regression `tta_grad_through_samples` (docs/contracts.md); paper "Test-time adaptation":
    /// the gradient must flow through sampled z. Evaluating the likelihood at
    /// the mean (eps = 0) leaves d NLL / d logvar at zero, so at the prior
    /// (where the KL gradient is zero too) sigma cannot move; through samples
    /// it does, and shrinks on the observed coordinate.
    #[test]
    fn tta_grad_through_samples() {
        let lik = GaussianLik { d: 2, y: 2.0, tau: 0.5 };
        let prior = Gaussian { mu: vec![0.0, 0.0], logvar: vec![0.0, 0.0] };
        let at_mean = objective_grad(&lik, &prior, &prior, &[0.0; 2 * 32], 1.0).unwrap();
        assert_eq!(at_mean.grad_logvar, vec![0.0, 0.0]);
        assert!(at_mean.grad_mu[0] < 0.0);
        let cfg = TtaConfig { steps: 20, samples: 32, step_size: 0.05, trust_radius: f32::INFINITY, lambda: 1.0 };
        let res = assimilate(&lik, &prior, &cfg, 1, 2).unwrap();
        assert!(res.posterior.logvar[0] < -0.3, "logvar moved to {}", res.posterior.logvar[0]);
        assert!(res.losses.last().unwrap() < &res.losses[0]);
    }

    #[test]
    fn trust_region_bounds_the_mean_shift() {
        let lik = GaussianLik { d: 2, y: 20.0, tau: 0.1 };
        let prior = Gaussian { mu: vec![0.0, 0.0], logvar: vec![0.0, 0.0] };
        let cfg = TtaConfig { steps: 50, samples: 8, step_size: 0.05, trust_radius: 0.25, lambda: 1.0 };
        let res = assimilate(&lik, &prior, &cfg, 1, 2).unwrap();
        assert!(res.mean_shift <= 0.25 + 1e-6 && res.mean_shift > 0.24, "shift {}", res.mean_shift);
    }

    /// A likelihood whose gradient is NaN everywhere (a broken head).
    struct NanLik;

    impl ProbeLikelihood for NanLik {
        fn latent_dim(&self) -> usize {
            2
        }
        fn nll_grad(&self, _z: &[f32], _m: usize, nll: &mut [f64], grad: &mut [f32]) {
            nll.fill(1.0);
            grad.fill(f32::NAN);
        }
    }

    /// A sharp likelihood (tau = 1e-3, the observation 20 prior standard
    /// deviations away) has gradients near 2e7: each step is capped at the
    /// trust radius on mu' and on logvar', and the update stays finite; a NaN
    /// gradient is a typed error, not a NaN posterior.
    #[test]
    fn steps_are_capped_and_divergence_is_refused() {
        let lik = GaussianLik { d: 2, y: 20.0, tau: 1e-3 };
        let prior = Gaussian { mu: vec![0.0, 0.3], logvar: vec![0.0, -1.0] };
        let cfg = TtaConfig { steps: 5, samples: 16, step_size: 0.05, trust_radius: 0.5, lambda: 1.0 };
        let res = assimilate(&lik, &prior, &cfg, 4, 7).unwrap();
        assert!(res.posterior.mu.iter().chain(&res.posterior.logvar).all(|x| x.is_finite()));
        assert!(res.mean_shift <= 0.5 + 1e-6, "shift {}", res.mean_shift);
        let moved = shift(&res.posterior.logvar, &prior.logvar);
        assert!(moved > 0.1 && moved <= 5.0 * 0.5 + 1e-5, "logvar moved {moved}");
        assert!(res.losses.iter().all(|l| l.is_finite()));
        match assimilate(&NanLik, &prior, &cfg, 0, 0) {
            Err(Error::ProbeDiverged { step: 0, loss }) => assert_eq!(loss, 1.0),
            other => panic!("expected ProbeDiverged at step 0, got {other:?}"),
        }
    }

    #[test]
    fn gradient_matches_finite_differences_of_the_same_draws() {
        let lik = GaussianLik { d: 2, y: 1.0, tau: 0.7 };
        let prior = Gaussian { mu: vec![0.1, -0.2], logvar: vec![-0.3, 0.2] };
        let q = Gaussian { mu: vec![0.4, -0.1], logvar: vec![-0.6, 0.1] };
        let mut eps = vec![0.0; 2 * 16];
        standard_normals(&mut rng_for(3, 3), &mut eps);
        let g = objective_grad(&lik, &prior, &q, &eps, 1.0).unwrap();
        let h = 1e-3_f32;
        for j in 0..2 {
            for which in 0..2 {
                let mut plus = q.clone();
                let mut minus = q.clone();
                let (p, m) =
                    if which == 0 { (&mut plus.mu, &mut minus.mu) } else { (&mut plus.logvar, &mut minus.logvar) };
                p[j] += h;
                m[j] -= h;
                let fd = (objective_grad(&lik, &prior, &plus, &eps, 1.0).unwrap().loss
                    - objective_grad(&lik, &prior, &minus, &eps, 1.0).unwrap().loss)
                    / (2.0 * h as f64);
                let an = if which == 0 { g.grad_mu[j] } else { g.grad_logvar[j] } as f64;
                assert!((fd - an).abs() < 2e-3, "coord {j} which {which}: fd {fd} analytic {an}");
            }
        }
    }

    #[test]
    fn bad_settings_are_refused() {
        let lik = GaussianLik { d: 2, y: 1.0, tau: 0.7 };
        let prior = Gaussian { mu: vec![0.0; 2], logvar: vec![0.0; 2] };
        for cfg in [
            TtaConfig { steps: 0, ..TtaConfig::default() },
            TtaConfig { lambda: 0.0, ..TtaConfig::default() },
            TtaConfig { trust_radius: -1.0, ..TtaConfig::default() },
            TtaConfig { step_size: f32::NAN, ..TtaConfig::default() },
        ] {
            assert!(matches!(assimilate(&lik, &prior, &cfg, 0, 0), Err(Error::InvalidArgument { .. })));
        }
        let short = Gaussian { mu: vec![0.0; 3], logvar: vec![0.0; 3] };
        assert!(matches!(assimilate(&lik, &short, &TtaConfig::default(), 0, 0), Err(Error::InputShape { .. })));
    }
}
