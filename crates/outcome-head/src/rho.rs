//! The node's reference measure rho over grasp candidates (Eq. action): the one sampler of the
//! candidates a decision draws when a latent carries none, for the decision node, its benchmark and
//! the Python tests and benchmarks that need "candidates from rho" (through the bindings'
//! `sample_rho`).
//!
//! The ChaCha20 stream of decision `seq` is `crate::rng_for(seed ^ RHO_KEY_TAG, seq)`, a different
//! key from the latent samples' `rng_for(seed, seq)`, so the two never share a block. Each candidate
//! consumes, in order: three translation draws, the rotation draws (one yaw for `top-down`, three for
//! `uniform`), and one width draw. A draw `u` is `(next_u64 >> 11) / 2^53` in [0, 1) (f64); a
//! coordinate is `lo + u (hi - lo)` computed in f64 and rounded to f32. `top-down` is
//! `Rz(2 pi u) Rx(pi)`, whose axis-angle is `pi (cos(pi u), sin(pi u), 0)`; `uniform` is Shoemake's
//! uniform quaternion, taken with `w >= 0`, as axis-angle with angle `2 acos w` in [0, pi].

use rand_core::Rng;

use crate::error::{Error, Result};

/// XOR-ed into the node seed to key the candidate stream ("rho_cand" in ASCII).
pub const RHO_KEY_TAG: u64 = 0x7268_6f5f_6361_6e64;

/// Values per candidate (Eq. action: translation, axis-angle, opening).
const ACTION_DIM: usize = 7;

/// How rho draws the rotation of a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RhoRotation {
    /// Approach straight down (gripper z = -world z) with a uniform yaw.
    TopDown,
    /// A uniformly random rotation (Haar measure).
    Uniform,
}

impl RhoRotation {
    /// The name used in configs and the bindings (`"top-down"`, `"uniform"`).
    pub fn name(self) -> &'static str {
        match self {
            RhoRotation::TopDown => "top-down",
            RhoRotation::Uniform => "uniform",
        }
    }

    /// The rotation law named `name`, or [`Error::InvalidArgument`] listing the names.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "top-down" => Ok(RhoRotation::TopDown),
            "uniform" => Ok(RhoRotation::Uniform),
            other => Err(Error::InvalidArgument {
                name: "rotation",
                message: format!("{other:?} is not a rotation law of rho (\"top-down\", \"uniform\")"),
            }),
        }
    }
}

/// The scene-independent reference measure rho: translation uniform in a box, the rotation law,
/// the opening uniform in `[width_min_m, width_max_m]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rho {
    /// Lower corner of the uniform translation box, metres.
    pub translation_min_m: [f32; 3],
    /// Upper corner of the uniform translation box, metres.
    pub translation_max_m: [f32; 3],
    /// Rotation law.
    pub rotation: RhoRotation,
    /// Smallest opening, metres.
    pub width_min_m: f32,
    /// Largest opening, metres.
    pub width_max_m: f32,
}

impl Default for Rho {
    /// The decision node's default `[rho]` (configs/node.toml).
    fn default() -> Self {
        Self {
            translation_min_m: [-0.08, -0.08, 0.01],
            translation_max_m: [0.08, 0.08, 0.12],
            rotation: RhoRotation::TopDown,
            width_min_m: 0.02,
            width_max_m: 0.08,
        }
    }
}

fn unit(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1_u64 << 53) as f64)
}

fn lerp(lo: f32, hi: f32, u: f64) -> f32 {
    (lo as f64 + u * (hi as f64 - lo as f64)) as f32
}

impl Rho {
    /// Checks the box and the opening range: finite, `min <= max` per coordinate.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, message: String| Err(Error::InvalidArgument { name, message });
        for i in 0..3 {
            let (lo, hi) = (self.translation_min_m[i], self.translation_max_m[i]);
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return bad("translation_min_m", format!("coordinate {i}: [{lo}, {hi}] is not a finite range"));
            }
        }
        let (lo, hi) = (self.width_min_m, self.width_max_m);
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return bad("width_min_m", format!("[{lo}, {hi}] is not a finite range"));
        }
        Ok(())
    }

    /// Draws `n` candidates (row-major n x 7) into `out` for decision `seq` of a node seeded `seed`.
    pub fn sample(&self, seed: u64, seq: u64, n: usize, out: &mut Vec<f32>) {
        let mut rng = crate::rng_for(seed ^ RHO_KEY_TAG, seq);
        out.clear();
        for _ in 0..n {
            let mut a = [0.0_f32; ACTION_DIM];
            for (i, slot) in a.iter_mut().enumerate().take(3) {
                *slot = lerp(self.translation_min_m[i], self.translation_max_m[i], unit(&mut rng));
            }
            let r = match self.rotation {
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
            a[6] = lerp(self.width_min_m, self.width_max_m, unit(&mut rng));
            out.extend_from_slice(&a);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproducible_and_inside_rho() {
        let rho = Rho::default();
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        rho.sample(5, 9, 8, &mut a);
        rho.sample(5, 9, 8, &mut b);
        rho.sample(5, 10, 8, &mut c);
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
        let rho = Rho { rotation: RhoRotation::Uniform, ..Rho::default() };
        let mut a = Vec::new();
        rho.sample(1, 2, 32, &mut a);
        let mut mean_angle = 0.0;
        for row in a.chunks_exact(7) {
            let angle = (row[3] * row[3] + row[4] * row[4] + row[5] * row[5]).sqrt();
            assert!(angle <= std::f32::consts::PI + 1e-5);
            mean_angle += angle / 32.0;
        }
        // Haar measure: E[angle] = pi/2 + 2/pi ~ 2.21.
        assert!((mean_angle - 2.21).abs() < 0.35, "{mean_angle}");
    }

    #[test]
    fn names_round_trip_and_bad_ranges_are_named() {
        for r in [RhoRotation::TopDown, RhoRotation::Uniform] {
            assert_eq!(RhoRotation::parse(r.name()).unwrap(), r);
        }
        assert!(RhoRotation::parse("sideways").is_err());
        let bad = Rho { width_min_m: 0.09, ..Rho::default() };
        assert!(matches!(bad.validate(), Err(Error::InvalidArgument { name: "width_min_m", .. })));
        assert!(Rho::default().validate().is_ok());
    }
}
