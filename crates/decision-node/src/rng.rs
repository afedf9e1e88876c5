//! The two seeded streams of one decision.
//!
//! * Latent samples: `outcome_head::rng_for(seed, seq)`, consumed inside
//!   [`outcome_head::Head::mixture_into`] (the scheme is documented in
//!   `outcome-head/src/mixture.rs`).
//! * Node-sampled candidates (a latent with `n_cand = 0`): rho's stream
//!   `outcome_head::rng_for(seed ^ RHO_KEY_TAG, seq)`, drawn by the one sampler
//!   [`outcome_head::Rho::sample`] (its draws are documented in
//!   `outcome-head/src/rho.rs`; Python reaches it as `outcome_bottleneck.sample_rho`).
//!
//! Both depend only on (seed, seq), so a replay of any suffix of a log, on
//! any number of threads, draws the same bytes.

pub use outcome_head::RHO_KEY_TAG;

use crate::config::RhoSection;

/// Draws `n` candidates (row-major n x 7) from the configured rho for decision `seq`.
pub fn sample_candidates(rho: &RhoSection, seed: u64, seq: u64, n: usize, out: &mut Vec<f32>) {
    rho.to_rho().sample(seed, seq, n, out);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_config_draws_what_the_crate_draws() {
        let rho = RhoSection::default();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        sample_candidates(&rho, 5, 9, 8, &mut a);
        outcome_head::Rho::default().sample(5, 9, 8, &mut b);
        assert_eq!(a, b, "the node's default [rho] is the crate's default");
        let uniform = RhoSection { rotation: crate::config::RhoRotation::Uniform, ..RhoSection::default() };
        sample_candidates(&uniform, 1, 2, 4, &mut a);
        let crate_uniform = outcome_head::Rho { rotation: outcome_head::RhoRotation::Uniform, ..Default::default() };
        crate_uniform.sample(1, 2, 4, &mut b);
        assert_eq!(a, b);
    }
}
