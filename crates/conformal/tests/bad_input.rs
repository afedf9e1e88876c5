//! Bad input is answered with typed errors.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: panics are failures

use conformal::{
    Aci, AciConfig, Calibration, Calibrator, Error, OnePerScene, Projection, Protocol, Scenes, SelectedAction,
    labels_from_ints, pair_scores,
};

fn small_calibration() -> Calibration {
    let scores: Vec<f64> = (0..50).map(|i| f64::from(i) / 50.0).collect();
    Calibration::from_scores(Protocol::OnePerScene, scores, 0.1).unwrap()
}

#[test]
fn non_finite_s() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let s = [0.2, 0.4, bad, 0.9];
        let y = [0, 1, 1, 0];
        assert!(matches!(Scenes::new(&s, &y, 2), Err(Error::NonFiniteScore { index: 2, .. })));
        assert!(matches!(pair_scores(&s, &y), Err(Error::NonFiniteScore { index: 2, .. })));
        let f = small_calibration().filter();
        assert!(matches!(f.filter(&s), Err(Error::NonFiniteScore { index: 2, .. })));
        assert!(matches!(f.accept_mask(&s), Err(Error::NonFiniteScore { index: 2, .. })));
        assert!(matches!(f.accepts(bad), Err(Error::NonFiniteScore { .. })));
        assert!(matches!(f.prediction_set(bad), Err(Error::NonFiniteScore { .. })));
        let mut aci = Aci::new(small_calibration(), 0.01).unwrap();
        assert!(matches!(aci.observe_pair(bad, 1), Err(Error::NonFiniteScore { .. })));
        assert_eq!(aci.state().t, 0, "a refused observation is not a step");
    }
    let mut aci = Aci::new(small_calibration(), 0.01).unwrap();
    assert!(matches!(aci.observe_score(f64::NAN), Err(Error::NonFiniteScore { .. })));
}

#[test]
fn accept_mask_is_accepts_of_each() {
    let f = small_calibration().filter();
    let s = [0.0, 0.05, 0.5, 0.95, 1.0];
    let want: Vec<bool> = s.iter().map(|&v| f.accepts(v).unwrap()).collect();
    assert_eq!(f.accept_mask(&s).unwrap(), want);
    assert!(want.iter().any(|&a| a) && !want.iter().all(|&a| a));
}

#[test]
fn s_outside_unit_interval() {
    let s = [0.2, 1.5];
    let y = [0, 1];
    assert!(matches!(
        Scenes::new(&s, &y, 1),
        Err(Error::ScoreOutOfRange { index: 1, value }) if value == 1.5
    ));
    assert!(matches!(small_calibration().filter().accepts(-0.1), Err(Error::ScoreOutOfRange { .. })));
}

#[test]
fn labels_other_than_zero_or_one() {
    let s = [0.2, 0.4, 0.6];
    assert!(matches!(Scenes::new(&s, &[0, 2, 1], 1), Err(Error::InvalidLabel { index: 1, label: 2 })));
    assert!(matches!(pair_scores(&s, &[1, 1, 255]), Err(Error::InvalidLabel { index: 2, label: 255 })));
    assert!(matches!(labels_from_ints(&[1, 0, -1]), Err(Error::InvalidLabel { index: 2, label: -1 })));
    assert_eq!(labels_from_ints(&[1, 0, 1]).unwrap(), vec![1, 0, 1]);
    let mut aci = Aci::new(small_calibration(), 0.01).unwrap();
    assert!(matches!(aci.observe_pair(0.5, 3), Err(Error::InvalidLabel { label: 3, .. })));
}

#[test]
fn alpha_outside_open_unit_interval() {
    for alpha in [0.0, 1.0, -0.1, 1.1, f64::NAN] {
        assert!(matches!(
            Calibration::from_scores(Protocol::OnePerScene, vec![0.1; 100], alpha),
            Err(Error::InvalidAlpha { .. })
        ));
        assert!(matches!(conformal::conformal_rank(100, alpha), Err(Error::InvalidAlpha { .. })));
        assert!(matches!(
            Aci::with_config(
                small_calibration(),
                AciConfig { target: alpha, gamma: 0.01, alpha_1: None, projection: None }
            ),
            Err(Error::InvalidAlpha { .. })
        ));
    }
}

#[test]
fn gamma_not_positive() {
    for gamma in [0.0, -0.01, f64::NAN, f64::INFINITY] {
        assert!(matches!(Aci::new(small_calibration(), gamma), Err(Error::InvalidGamma { .. })));
    }
}

#[test]
fn bad_projection_and_initial_level() {
    let cfg = |projection, alpha_1| AciConfig { target: 0.1, gamma: 0.01, alpha_1, projection };
    for (lower, upper) in [(0.5, 0.5), (0.6, 0.1), (f64::NAN, 0.5), (0.0, f64::INFINITY)] {
        assert!(matches!(
            Aci::with_config(small_calibration(), cfg(Some(Projection { lower, upper }), None)),
            Err(Error::InvalidProjection { .. })
        ));
    }
    assert!(matches!(
        Aci::with_config(small_calibration(), cfg(None, Some(f64::NAN))),
        Err(Error::InvalidLevel { .. })
    ));
}

#[test]
fn empty_calibration_set() {
    assert!(matches!(Calibration::from_scores(Protocol::OnePerScene, vec![], 0.1), Err(Error::EmptyCalibration)));
    let empty = Scenes::new(&[], &[], 8).unwrap();
    assert!(matches!(OnePerScene { seed: 1 }.calibrate(&empty, 0.1), Err(Error::EmptyCalibration)));
    assert!(matches!(SelectedAction.calibrate(&empty, 0.1), Err(Error::EmptyCalibration)));
}

#[test]
fn shapes_and_inadmissible_scores() {
    assert!(matches!(Scenes::new(&[0.5; 5], &[1; 4], 1), Err(Error::ShapeMismatch { expected: 5, found: 4, .. })));
    assert!(matches!(Scenes::new(&[0.5; 5], &[1; 5], 2), Err(Error::ShapeMismatch { .. })));
    assert!(matches!(Scenes::new(&[0.5; 4], &[1; 4], 0), Err(Error::ShapeMismatch { .. })));
    let mut scores = vec![0.3; 30];
    scores[7] = f64::NEG_INFINITY;
    assert!(matches!(
        Calibration::from_scores(Protocol::OnePerScene, scores.clone(), 0.1),
        Err(Error::InadmissibleScore { index: 7, .. })
    ));
    assert!(Calibration::from_scores(Protocol::SelectedAction, scores.clone(), 0.1).is_ok());
    scores[7] = f64::NAN;
    assert!(matches!(
        Calibration::from_scores(Protocol::SelectedAction, scores, 0.1),
        Err(Error::InadmissibleScore { index: 7, .. })
    ));
}
