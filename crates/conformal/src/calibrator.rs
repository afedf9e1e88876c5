//! The calibrators, all behind one trait.

use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

use crate::error::{Error, Result};
use crate::scenes::Scenes;
use crate::split::{Calibration, Protocol, score};

/// A way of turning calibration scenes into exchangeable unit scores.
///
/// For every calibrator, the event "the unit score of a fresh test scene is
/// `<= q_hat`" is the event its guarantee is about ([`crate::Filter::covers`]),
/// so one generic test suite checks all of them.
pub trait Calibrator {
    /// The protocol recorded in `calibration.json`.
    fn protocol(&self) -> Protocol;

    /// The seed of the outcome-independent randomisation, if any.
    fn seed(&self) -> Option<u64> {
        None
    }

    /// The unit nonconformity scores of `scenes`, in scene order.
    fn unit_scores(&self, scenes: &Scenes<'_>) -> Vec<f64>;

    /// Calibrates at level `alpha`.
    ///
    /// # Errors
    /// As [`Calibration::from_scores`]: [`crate::Error::InvalidAlpha`],
    /// [`crate::Error::EmptyCalibration`] (no scene),
    /// [`crate::Error::CalibrationTooSmall`].
    fn calibrate(&self, scenes: &Scenes<'_>, alpha: f64) -> Result<Calibration> {
        Ok(Calibration::from_scores(self.protocol(), self.unit_scores(scenes), alpha)?.with_seed(self.seed()))
    }
}

/// The one-per-scene protocol: a prespecified seeded randomisation,
/// independent of outcomes, picks one candidate per scene; the unit score is
/// that pair's Eq. scores value. The marginal pairwise coverage theorem applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OnePerScene {
    /// Seed of the candidate choice.
    pub seed: u64,
}

impl OnePerScene {
    /// The candidate index chosen in each of `n_scenes` scenes of `n_cand`
    /// candidates. The generator is `rand_chacha::ChaCha8Rng` seeded by
    /// `SeedableRng::seed_from_u64(seed)`; scene `i` takes the `i`-th draw of
    /// an unbiased uniform integer below `n_cand` (Lemire's multiply-and-reject
    /// on `next_u64`). The choice depends only on `(seed, i, n_cand)`, never on
    /// `s` or the labels.
    pub fn choices(&self, n_scenes: usize, n_cand: usize) -> Vec<usize> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        (0..n_scenes).map(|_| uniform_below(&mut rng, n_cand as u64) as usize).collect()
    }

    /// [`OnePerScene::choices`] for sizes given by a caller (not read from validated
    /// [`crate::Scenes`]).
    ///
    /// # Errors
    /// [`crate::Error::ShapeMismatch`] when `n_cand == 0` (a scene without candidates has no choice).
    pub fn checked_choices(&self, n_scenes: usize, n_cand: usize) -> Result<Vec<usize>> {
        if n_cand == 0 {
            return Err(crate::Error::ShapeMismatch { what: "candidates per scene", expected: 1, found: 0 });
        }
        Ok(self.choices(n_scenes, n_cand))
    }
}

/// An unbiased uniform integer in `0..n` (`n >= 1`), Lemire (2019).
fn uniform_below(rng: &mut impl Rng, n: u64) -> u64 {
    let n = n.max(1);
    let threshold = n.wrapping_neg() % n; // 2^64 mod n
    loop {
        let m = u128::from(rng.next_u64()) * u128::from(n);
        if (m as u64) >= threshold {
            return (m >> 64) as u64;
        }
    }
}

impl Calibrator for OnePerScene {
    fn protocol(&self) -> Protocol {
        Protocol::OnePerScene
    }

    fn seed(&self) -> Option<u64> {
        Some(self.seed)
    }

    fn unit_scores(&self, scenes: &Scenes<'_>) -> Vec<f64> {
        let choices = self.choices(scenes.n_scenes(), scenes.n_cand());
        scenes.iter().zip(choices).map(|((s, y), j)| score(s[j], y[j])).collect()
    }
}

/// The all-pairs protocol: every candidate of every scene. The scores are
/// clustered by scene, so they are not exchangeable units and its output is
/// descriptive empirical pairwise coverage only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AllPairs;

impl Calibrator for AllPairs {
    fn protocol(&self) -> Protocol {
        Protocol::AllPairs
    }

    fn unit_scores(&self, scenes: &Scenes<'_>) -> Vec<f64> {
        scenes.s().iter().zip(scenes.success()).map(|(&s, &y)| score(s, y)).collect()
    }
}

/// The selected-action (max-over-candidates) calibrator. Per scene,
/// `E = max { s_j : candidate j fails }` (`-inf` when none fails); `q_hat` is
/// the conformal quantile of `E` over scenes; at test time a candidate is
/// accepted only if `s > q_hat`. With probability `>= 1 - alpha` over a fresh
/// exchangeable scene, every accepted candidate succeeds, hence so does the
/// executed one. Needs labels for every candidate of a calibration scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SelectedAction;

impl SelectedAction {
    /// `max { s_j : success_j = 0 }`, or `-inf` when every candidate succeeds.
    pub fn scene_score(s: &[f64], success: &[u8]) -> f64 {
        s.iter().zip(success).filter(|&(_, &y)| y == 0).map(|(&v, _)| v).fold(f64::NEG_INFINITY, f64::max)
    }
}

impl Calibrator for SelectedAction {
    fn protocol(&self) -> Protocol {
        Protocol::SelectedAction
    }

    fn unit_scores(&self, scenes: &Scenes<'_>) -> Vec<f64> {
        scenes.iter().map(|(s, y)| Self::scene_score(s, y)).collect()
    }
}

impl Protocol {
    /// The calibrator of this protocol; `seed` is the candidate randomisation
    /// of one-per-scene (ignored by the others).
    ///
    /// # Errors
    /// [`Error::MissingSeed`] for one-per-scene without a seed.
    pub fn calibrator(self, seed: Option<u64>) -> Result<Box<dyn Calibrator + Send + Sync>> {
        Ok(match (self, seed) {
            (Protocol::OnePerScene, Some(seed)) => Box::new(OnePerScene { seed }),
            (Protocol::OnePerScene, None) => return Err(Error::MissingSeed),
            (Protocol::AllPairs, _) => Box::new(AllPairs),
            (Protocol::SelectedAction, _) => Box::new(SelectedAction),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_below_is_in_range_and_roughly_uniform() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut counts = [0_u32; 7];
        for _ in 0..70_000 {
            counts[uniform_below(&mut rng, 7) as usize] += 1;
        }
        for c in counts {
            assert!((9_400..10_600).contains(&c), "{counts:?}");
        }
    }

    #[test]
    fn choices_are_reproducible_and_label_free() {
        assert!(OnePerScene { seed: 3 }.checked_choices(4, 0).is_err());
        assert_eq!(OnePerScene { seed: 3 }.checked_choices(100, 8).unwrap(), OnePerScene { seed: 3 }.choices(100, 8));
        let a = OnePerScene { seed: 3 }.choices(100, 8);
        let b = OnePerScene { seed: 3 }.choices(100, 8);
        let c = OnePerScene { seed: 4 }.choices(100, 8);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|&j| j < 8));
    }

    #[test]
    fn calibrator_by_protocol_name() {
        for name in ["one-per-scene", "all-pairs", "selected-action"] {
            let p: Protocol = name.parse().unwrap();
            assert_eq!(p.calibrator(Some(1)).unwrap().protocol(), p);
            assert_eq!(p.as_str(), name);
        }
        assert_eq!(Protocol::OnePerScene.calibrator(Some(9)).unwrap().seed(), Some(9));
        assert!(matches!(Protocol::OnePerScene.calibrator(None), Err(Error::MissingSeed)));
        assert_eq!(Protocol::SelectedAction.calibrator(None).unwrap().protocol(), Protocol::SelectedAction);
        let e = "pairs".parse::<Protocol>().unwrap_err();
        assert!(matches!(&e, Error::UnknownProtocol { name } if name == "pairs"), "{e}");
        assert!(e.to_string().contains("\"pairs\""), "{e}");
    }

    #[test]
    fn enum_names_are_the_serialised_names() {
        use crate::{AcceptRule, Regime};
        for r in [Regime::OrderStatistic, Regime::FullSet, Regime::EmptySet] {
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{}\"", r.as_str()));
        }
        for r in [AcceptRule::Singleton, AcceptRule::AboveThreshold] {
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{r}\""));
        }
        for p in [Protocol::OnePerScene, Protocol::AllPairs, Protocol::SelectedAction] {
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{p}\""));
        }
    }

    #[test]
    fn selected_scene_score() {
        assert_eq!(SelectedAction::scene_score(&[0.9, 0.4, 0.7], &[1, 0, 0]), 0.7);
        assert_eq!(SelectedAction::scene_score(&[0.9, 0.4], &[1, 1]), f64::NEG_INFINITY);
    }
}
