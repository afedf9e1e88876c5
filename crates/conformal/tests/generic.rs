//! One test suite, generic over the [`Calibrator`] trait, run for every
//! calibrator (STYLE practice 6).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: panics are failures

mod common;

use common::{SplitMix64, simulate_noisy_scenes, simulate_scenes};
use conformal::diagnostics::evaluate;
use conformal::{
    AllPairs, Calibration, Calibrator, Error, OnePerScene, PredictionSet, Protocol, Regime, Scenes, SelectedAction,
    min_calibration_size,
};

fn calibrators() -> Vec<Box<dyn Calibrator>> {
    vec![Box::new(OnePerScene { seed: 17 }), Box::new(AllPairs), Box::new(SelectedAction)]
}

fn for_each(f: impl Fn(&dyn Calibrator)) {
    for c in calibrators() {
        f(c.as_ref());
    }
}

#[test]
fn q_hat_is_the_rank_th_unit_score() {
    for_each(|c| {
        let mut rng = SplitMix64(1);
        let (s, y) = simulate_scenes(&mut rng, 300, 4);
        let scenes = Scenes::new(&s, &y, 4).unwrap();
        let mut units = c.unit_scores(&scenes);
        let expected_n = if c.protocol() == Protocol::AllPairs { 1200 } else { 300 };
        assert_eq!(units.len(), expected_n);
        units.sort_by(f64::total_cmp);
        for alpha in [0.01, 0.05, 0.1, 0.25, 0.5, 0.9] {
            let cal = c.calibrate(&scenes, alpha).unwrap();
            assert_eq!(cal.protocol(), c.protocol());
            assert_eq!(cal.seed(), c.seed());
            assert_eq!(cal.scores(), &units[..]);
            assert_eq!(cal.q_hat(), units[cal.rank() - 1]);
            assert_eq!(cal.is_descriptive(), c.protocol() == Protocol::AllPairs);
        }
    });
}

#[test]
fn q_hat_monotone_in_alpha() {
    for_each(|c| {
        let mut rng = SplitMix64(2);
        let (s, y) = simulate_noisy_scenes(&mut rng, 500, 8);
        let scenes = Scenes::new(&s, &y, 8).unwrap();
        let cal = c.calibrate(&scenes, 0.1).unwrap();
        let mut prev = f64::INFINITY;
        for i in 1..1000 {
            let f = cal.filter_at(f64::from(i) / 1000.0).unwrap();
            assert!(f.q_hat <= prev, "{:?} at {}", c.protocol(), f.alpha_t);
            prev = f.q_hat;
        }
    });
}

#[test]
fn refuses_below_min_size_for_every_calibrator() {
    for_each(|c| {
        for alpha in [0.1, 0.05, 0.3] {
            let need = min_calibration_size(alpha).unwrap() as usize;
            // n_cand = 1 so that every protocol has one unit per scene.
            let s = vec![0.7; need];
            let y = vec![0_u8; need];
            let ok = Scenes::new(&s, &y, 1).unwrap();
            assert!(c.calibrate(&ok, alpha).is_ok());
            let short = Scenes::new(&s[1..], &y[1..], 1).unwrap();
            assert!(matches!(
                c.calibrate(&short, alpha),
                Err(Error::CalibrationTooSmall { n, required, .. })
                    if n == need - 1 && required == need as u64
            ));
        }
        let empty = Scenes::new(&[], &[], 8).unwrap();
        assert!(matches!(c.calibrate(&empty, 0.1), Err(Error::EmptyCalibration)));
        let s = [0.5; 40];
        let y = [1_u8; 40];
        let scenes = Scenes::new(&s, &y, 1).unwrap();
        for alpha in [0.0, 1.0, -0.5, 2.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(c.calibrate(&scenes, alpha), Err(Error::InvalidAlpha { .. })));
        }
    });
}

#[test]
fn guarantee_event_is_unit_score_below_q_hat() {
    for_each(|c| {
        let mut rng = SplitMix64(3);
        let (s, y) = simulate_noisy_scenes(&mut rng, 400, 8);
        let cal = c.calibrate(&Scenes::new(&s, &y, 8).unwrap(), 0.1).unwrap();
        let filter = cal.filter();
        let (ts, ty) = simulate_noisy_scenes(&mut rng, 2000, 8);
        let test = Scenes::new(&ts, &ty, 8).unwrap();
        for (scene_s, scene_y) in test.iter() {
            let units = c.unit_scores(&Scenes::new(scene_s, scene_y, 8).unwrap());
            match c.protocol() {
                Protocol::SelectedAction => {
                    let accepted_failure =
                        scene_s.iter().zip(scene_y).any(|(&v, &l)| l == 0 && filter.accepts(v).unwrap());
                    assert_eq!(filter.covers(units[0]), !accepted_failure);
                }
                _ => {
                    for (&v, &l) in scene_s.iter().zip(scene_y) {
                        let covered = filter.prediction_set(v).unwrap().contains(l);
                        assert_eq!(filter.covers(conformal::score(v, l)), covered);
                        if filter.accepts(v).unwrap() {
                            assert_eq!(filter.prediction_set(v).unwrap(), PredictionSet::One);
                        }
                    }
                }
            }
        }
    });
}

#[test]
fn empirically_valid_on_exchangeable_scenes() {
    for_each(|c| {
        let mut rng = SplitMix64(4);
        for alpha in [0.1, 0.2] {
            let (draws, mut mean) = (60, 0.0);
            for _ in 0..draws {
                let (s, y) = simulate_scenes(&mut rng, 300, 8);
                let cal = c.calibrate(&Scenes::new(&s, &y, 8).unwrap(), alpha).unwrap();
                let (ts, ty) = simulate_scenes(&mut rng, 4000, 8);
                let units = c.unit_scores(&Scenes::new(&ts, &ty, 8).unwrap());
                let q = cal.q_hat();
                mean += units.iter().filter(|&&u| u <= q).count() as f64 / units.len() as f64;
            }
            mean /= f64::from(draws);
            // Standard error of the mean is below 0.003 for every protocol.
            assert!(
                mean >= 1.0 - alpha - 0.01 && mean <= 1.0 - alpha + 0.02,
                "{:?} alpha {alpha}: mean coverage {mean}",
                c.protocol()
            );
        }
    });
}

#[test]
fn fail_closed_levels_accept_nothing() {
    for_each(|c| {
        let mut rng = SplitMix64(5);
        let (s, y) = simulate_scenes(&mut rng, 200, 8);
        let scenes = Scenes::new(&s, &y, 8).unwrap();
        let cal = c.calibrate(&scenes, 0.2).unwrap();
        let n = cal.n() as f64;
        for (alpha_t, regime) in [
            (0.0, Regime::FullSet),
            (-0.3, Regime::FullSet),
            (0.5 / (n + 1.0), Regime::FullSet),
            (1.0, Regime::EmptySet),
            (1.7, Regime::EmptySet),
        ] {
            let f = cal.filter_at(alpha_t).unwrap();
            assert_eq!(f.regime, regime, "alpha_t {alpha_t}");
            assert!(f.filter(&s).unwrap().is_empty(), "alpha_t {alpha_t}");
            let report = evaluate(&f, &scenes).unwrap();
            assert_eq!(report.abstention_rate, 1.0);
            assert_eq!(report.n_accepted, 0);
            assert_eq!(report.singleton_precision, None);
            let set = f.prediction_set(0.999).unwrap();
            match regime {
                Regime::FullSet => assert_eq!(set, PredictionSet::Both),
                _ => assert_eq!(set, PredictionSet::Empty),
            }
        }
        for alpha_t in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(matches!(cal.filter_at(alpha_t), Err(Error::InvalidLevel { .. })));
        }
    });
}

#[test]
fn calibration_json_round_trips_bit_exact() {
    let dir = std::env::temp_dir().join(format!("conformal-generic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for_each(|c| {
        let mut rng = SplitMix64(6);
        // 4 candidates and high success: some scenes have no failure (-inf).
        let (s, _) = simulate_scenes(&mut rng, 500, 4);
        let y: Vec<u8> = s.iter().map(|&p| rng.bernoulli(p.sqrt())).collect();
        let cal =
            c.calibrate(&Scenes::new(&s, &y, 4).unwrap(), 0.07).unwrap().with_bundle_hash(Some("sha256:abc".into()));
        let path = dir.join(format!("{}.json", c.protocol()));
        cal.write_json(&path).unwrap();
        let back = Calibration::read_json(&path).unwrap();
        assert_eq!(back, cal);
        for (a, b) in back.scores().iter().zip(cal.scores()) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        if c.protocol() == Protocol::SelectedAction {
            assert_eq!(cal.scores()[0], f64::NEG_INFINITY);
        }
    });
    std::fs::remove_dir_all(&dir).unwrap();
}
