//! The ACI recursion: level refresh, fail-closed rule, projection, logging.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: panics are failures

mod common;

use common::SplitMix64;
use conformal::{Aci, AciConfig, AciStep, Calibration, Projection, Protocol, Regime};

fn calibration(n: usize, seed: u64) -> Calibration {
    let mut rng = SplitMix64(seed);
    let scores = (0..n).map(|_| rng.uniform()).collect();
    Calibration::from_scores(Protocol::OnePerScene, scores, 0.1).unwrap()
}

#[test]
fn level_refresh_matches_a_fresh_calibration() {
    let cal = calibration(500, 1);
    let mut aci = Aci::new(cal.clone(), 0.02).unwrap();
    let mut rng = SplitMix64(2);
    for _ in 0..3000 {
        let f = aci.filter();
        let alpha_t = aci.alpha_t();
        if alpha_t > 0.0 && alpha_t < 1.0 {
            match Calibration::from_scores(Protocol::OnePerScene, cal.scores().to_vec(), alpha_t) {
                Ok(fresh) => {
                    assert_eq!(f.regime, Regime::OrderStatistic);
                    assert_eq!(f.q_hat, fresh.q_hat());
                }
                Err(_) => assert_eq!(f.regime, Regime::FullSet),
            }
        }
        aci.update(rng.uniform() < 0.25);
    }
}

#[test]
fn recursion_and_identity() {
    let cal = calibration(200, 3);
    let mut aci = Aci::new(cal, 0.01).unwrap();
    let step = aci.update(true);
    assert_eq!(step.t, 1);
    assert_eq!(step.alpha_t, 0.1);
    assert!((step.alpha_next - (0.1 + 0.01 * (0.1 - 1.0))).abs() < 1e-15);
    let step = aci.update(false);
    assert_eq!(step.t, 2);
    assert!((step.alpha_next - (0.091 + 0.01 * 0.1)).abs() < 1e-15);
    assert_eq!(step.mean_err, 0.5);
    assert!((step.mean_err - 0.1 - step.anchor_gap).abs() < 1e-12);
    let state = aci.state();
    assert_eq!((state.t, state.n_err), (2, 1));
    assert_eq!(state.alpha_t, step.alpha_next);
}

#[test]
fn out_of_range_levels_fail_closed_and_recover() {
    // Errors every step drive alpha_t below 0: the full set {0,1}, nothing
    // accepted, no error (every label is covered), so alpha_t climbs back.
    let cal = calibration(100, 4);
    let mut aci =
        Aci::with_config(cal.clone(), AciConfig { target: 0.1, gamma: 0.05, alpha_1: None, projection: None }).unwrap();
    for _ in 0..3 {
        aci.update(true);
    }
    assert!(aci.alpha_t() <= 0.0);
    let f = aci.filter();
    assert_eq!((f.regime, f.q_hat), (Regime::FullSet, f64::INFINITY));
    assert!(f.filter(&[0.0, 0.5, 0.999, 1.0]).unwrap().is_empty());
    let step = aci.observe_pair(1.0, 1).unwrap();
    assert!(!step.err);
    assert!(step.alpha_next > step.alpha_t);

    // Starting at alpha_1 >= 1: the empty set, every step an error, the level falls.
    let mut aci =
        Aci::with_config(cal, AciConfig { target: 0.1, gamma: 0.05, alpha_1: Some(1.02), projection: None }).unwrap();
    let f = aci.filter();
    assert_eq!((f.regime, f.q_hat), (Regime::EmptySet, f64::NEG_INFINITY));
    assert!(f.filter(&[0.0, 0.5, 1.0]).unwrap().is_empty());
    let step = aci.observe_pair(1.0, 1).unwrap();
    assert!(step.err);
    assert!(step.alpha_next < 1.0);
    assert_eq!(aci.filter().regime, Regime::OrderStatistic);
}

#[test]
fn projection_clamps_and_reports() {
    let cal = calibration(100, 5);
    let mut aci = Aci::with_config(
        cal,
        AciConfig { target: 0.1, gamma: 0.05, alpha_1: None, projection: Some(Projection { lower: 0.05, upper: 0.5 }) },
    )
    .unwrap();
    let step = aci.update(true);
    assert!((step.alpha_next_unprojected - 0.055).abs() < 1e-15);
    assert!(!step.projected);
    let step = aci.update(true);
    assert!(step.projected);
    assert_eq!(step.alpha_next, 0.05);
    assert!(step.alpha_next_unprojected < 0.05);
    for _ in 0..200 {
        let s = aci.update(false);
        assert!((0.05..=0.5).contains(&s.alpha_next));
    }
    assert_eq!(aci.alpha_t(), 0.5);
}

#[test]
fn steps_serialise_for_logging() {
    let cal = calibration(100, 6);
    let mut aci =
        Aci::with_config(cal, AciConfig { target: 0.1, gamma: 0.05, alpha_1: Some(-0.2), projection: None }).unwrap();
    let step = aci.update(false);
    let text = serde_json::to_string(&step).unwrap();
    assert!(text.contains(r#""q_hat":"inf""#), "{text}");
    assert!(text.contains(r#""regime":"full-set""#), "{text}");
    let back: AciStep = serde_json::from_str(&text).unwrap();
    assert_eq!(back, step);
    let step = aci.update(true);
    let back: AciStep = serde_json::from_str(&serde_json::to_string(&step).unwrap()).unwrap();
    assert_eq!(back, step);
    let state = serde_json::to_string(&aci.state()).unwrap();
    assert!(state.contains(r#""n_err":1"#), "{state}");
    let filter = serde_json::to_string(&aci.filter()).unwrap();
    assert!(filter.contains(r#""rule":"singleton""#), "{filter}");
}
