//! The two seeded streams of one decision.
//!
//! * Latent samples: `outcome_head::rng_for(seed, seq)`, consumed inside
//!   [`outcome_head::Head::mixture_into`] (the scheme is documented in
//!   `outcome-head/src/mixture.rs`).
//! * Node-sampled candidates (a latent with `n_cand = 0`): the ChaCha20 stream
//!   `outcome_head::rng_for(seed ^ RHO_KEY_TAG, seq)`, a different key, so the
//!   two streams never share a block. Each candidate consumes, in order:
//!   three translation draws, the rotation draws (one yaw for `top-down`,
//!   three for `uniform`), and one width draw. A draw `u` is
//!   `(next_u64 >> 11) / 2^53` in [0, 1) (f64); a coordinate is
//!   `lo + u (hi - lo)` computed in f64 and rounded to f32.
//!   `top-down` is `Rz(2 pi u) Rx(pi)`, whose axis-angle is `pi (cos(pi u),
//!   sin(pi u), 0)`; `uniform` is Shoemake's uniform quaternion, taken with
//!   `w >= 0`, as axis-angle with angle `2 acos w` in [0, pi].
//!
//! Both depend only on (seed, seq), so a replay of any suffix of a log, on
//! any number of threads, draws the same bytes.

use rand_core::Rng;

use crate::config::{RhoRotation, RhoSection};
use crate::msg::ACTION_DIM;

/// XOR-ed into the node seed to key the candidate stream ("rho_cand" in ASCII).
pub const RHO_KEY_TAG: u64 = 0x7268_6f5f_6361_6e64;

fn unit(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1_u64 << 53) as f64)
}

fn lerp(lo: f32, hi: f32, u: f64) -> f32 {
    (lo as f64 + u * (hi as f64 - lo as f64)) as f32
}

/// Draws `n` candidates (row-major n x 7) from rho for decision `seq`.
pub fn sample_candidates(rho: &RhoSection, seed: u64, seq: u64, n: usize, out: &mut Vec<f32>) {
    let mut rng = outcome_head::rng_for(seed ^ RHO_KEY_TAG, seq);
    out.clear();
    for _ in 0..n {
        let mut a = [0.0_f32; ACTION_DIM];
        for (i, slot) in a.iter_mut().enumerate().take(3) {
            *slot = lerp(rho.translation_min_m[i], rho.translation_max_m[i], unit(&mut rng));
        }
        let r = match rho.rotation {
            RhoRotation::TopDown => {
                let half = std::f64::consts::PI * unit(&mut rng);
                [std::f64::consts::PI * half.cos(), std::f64::consts::PI * half.sin(), 0.0]
            }
            RhoRotation::Uniform => {
                let (u1, u2, u3) = (unit(&mut rng), unit(&mut rng), unit(&mut rng));
                let tau = std::f64::consts::TAU;
                let (a1, a2) = ((1.0 - u1).sqrt(), u1.sqrt());
                let mut q =
                    [a1 * (tau * u2).sin(), a1 * (tau * u2).cos(), a2 * (tau * u3).sin(), a2 * (tau * u3).cos()];
                if q[3] < 0.0 {
                    q.iter_mut().for_each(|x| *x = -*x);
                }
                let norm_xyz = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
                if norm_xyz < 1e-12 {
                    [0.0, 0.0, 0.0]
                } else {
                    let angle = 2.0 * q[3].clamp(-1.0, 1.0).acos();
                    [angle * q[0] / norm_xyz, angle * q[1] / norm_xyz, angle * q[2] / norm_xyz]
                }
            }
        };
        for i in 0..3 {
            a[3 + i] = r[i] as f32;
        }
        a[6] = lerp(rho.width_min_m, rho.width_max_m, unit(&mut rng));
        out.extend_from_slice(&a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproducible_and_inside_rho() {
        let rho = RhoSection::default();
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        sample_candidates(&rho, 5, 9, 8, &mut a);
        sample_candidates(&rho, 5, 9, 8, &mut b);
        sample_candidates(&rho, 5, 10, 8, &mut c);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!(a.len(), 56);
        for row in a.chunks_exact(7) {
            for i in 0..3 {
                assert!(row[i] >= rho.translation_min_m[i] && row[i] <= rho.translation_max_m[i]);
            }
            let angle = (row[3] * row[3] + row[4] * row[4] + row[5] * row[5]).sqrt();
            assert!((angle - std::f32::consts::PI).abs() < 1e-5, "top-down is a half turn");
            assert_eq!(row[5], 0.0);
            assert!(row[6] >= rho.width_min_m && row[6] <= rho.width_max_m);
        }
    }

    #[test]
    fn uniform_rotation_angles_within_branch() {
        let rho = RhoSection { rotation: RhoRotation::Uniform, ..RhoSection::default() };
        let mut a = Vec::new();
        sample_candidates(&rho, 1, 2, 32, &mut a);
        let mut mean_angle = 0.0;
        for row in a.chunks_exact(7) {
            let angle = (row[3] * row[3] + row[4] * row[4] + row[5] * row[5]).sqrt();
            assert!(angle <= std::f32::consts::PI + 1e-5);
            mean_angle += angle / 32.0;
        }
        // Haar measure: E[angle] = pi/2 + 2/pi ~ 2.21.
        assert!((mean_angle - 2.21).abs() < 0.35, "{mean_angle}");
    }
}
