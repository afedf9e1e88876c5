//! Bad input is answered with typed errors.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use common::*;
use parry3d_f64::math::Pose;
use std::path::Path;
use wrench::*;

fn good() -> ([f64; 14], [f64; 7]) {
    (state([0.0; 3], [0.0; 3], [0.03, 0.02, 0.05], 0.5, 0.3, [0.0; 3]), side_grasp([0.0; 3], 0.075))
}

#[test]
fn non_finite_state_and_action() {
    let g = gripper();
    let (x, a) = good();
    for (i, bad) in [(4usize, f64::NAN), (12, f64::INFINITY), (9, f64::NEG_INFINITY)] {
        let mut xb = x;
        xb[i] = bad;
        match evaluate_vectors(&xb, &a, &g) {
            Err(Error::NonFiniteState { index, .. }) => assert_eq!(index, i),
            other => panic!("expected NonFiniteState, got {other:?}"),
        }
    }
    for i in [0usize, 5, 6] {
        let mut ab = a;
        ab[i] = f64::NAN;
        match evaluate_vectors(&x, &ab, &g) {
            Err(Error::NonFiniteAction { index, .. }) => assert_eq!(index, i),
            other => panic!("expected NonFiniteAction, got {other:?}"),
        }
    }
    assert!(matches!(evaluate_vectors(&x[..13], &a, &g), Err(Error::ShapeMismatch { expected: 14, found: 13, .. })));
}

#[test]
fn non_positive_extents_friction_mass() {
    let p = Pose::IDENTITY;
    assert!(matches!(
        ObjectState::new(p, [0.01, -0.02, 0.03], 0.5, 0.3, [0.0; 3]),
        Err(Error::NonPositiveExtent { axis: 1, .. })
    ));
    assert!(matches!(
        ObjectState::new(p, [0.0, 0.02, 0.03], 0.5, 0.3, [0.0; 3]),
        Err(Error::NonPositiveExtent { axis: 0, .. })
    ));
    assert!(matches!(
        ObjectState::new(p, [0.01, 0.02, 0.03], 0.0, 0.3, [0.0; 3]),
        Err(Error::NonPositiveFriction { .. })
    ));
    assert!(matches!(
        ObjectState::new(p, [0.01, 0.02, 0.03], -0.5, 0.3, [0.0; 3]),
        Err(Error::NonPositiveFriction { .. })
    ));
    assert!(matches!(ObjectState::new(p, [0.01, 0.02, 0.03], 0.5, 0.0, [0.0; 3]), Err(Error::NonPositiveMass { .. })));
    // A log half-extent that overflows (or underflows) once exponentiated.
    let (mut x, _) = good();
    x[8] = 1000.0;
    assert!(matches!(ObjectState::from_vector(&x), Err(Error::NonPositiveExtent { axis: 2, .. })));
    x[8] = -1000.0;
    assert!(matches!(ObjectState::from_vector(&x), Err(Error::NonPositiveExtent { axis: 2, .. })));
    let (mut x, _) = good();
    x[9] = -1000.0;
    assert!(matches!(ObjectState::from_vector(&x), Err(Error::NonPositiveFriction { .. })));
}

#[test]
fn negative_or_too_wide_opening() {
    let g = gripper();
    let (x, mut a) = good();
    a[6] = -0.001;
    assert!(matches!(evaluate_vectors(&x, &a, &g), Err(Error::NegativeWidth { .. })));
    a[6] = 0.2;
    assert!(matches!(evaluate_vectors(&x, &a, &g), Err(Error::WidthAboveMaximum { .. })));
}

#[test]
fn batch_shapes_and_first_error() {
    let g = gripper();
    let (x, a) = good();
    let states: Vec<f64> = [x, x].concat();
    let actions: Vec<f64> = [a, a, a, a].concat();
    let out = evaluate_batch(&states, &actions, 2, &g).unwrap();
    assert_eq!(out.len(), 4);
    assert!(out.iter().all(|e| e == &out[0]));
    assert!(matches!(evaluate_batch(&states, &actions[..21], 2, &g), Err(Error::ShapeMismatch { .. })));
    let mut bad = actions.clone();
    bad[3 * 7 + 6] = -1.0;
    assert!(matches!(evaluate_batch(&states, &bad, 2, &g), Err(Error::NegativeWidth { .. })));
}

#[test]
fn obb_bad_points() {
    assert!(matches!(fit_obb(&[]), Err(Error::EmptyPointSet)));
    assert!(matches!(fit_obb(&[[0.0; 3], [1.0, f64::NAN, 0.0]]), Err(Error::NonFinitePoint { index: 1 })));
}

fn config_text() -> String {
    std::fs::read_to_string(GripperConfig::repository_default_path()).unwrap()
}

#[test]
fn config_errors_name_file_and_field() {
    let file = Path::new("test-gripper.toml");
    let text = config_text();
    let cases = [
        ("max_opening_m = 0.08", "max_opening_m = -0.08", "gripper.max_opening_m"),
        ("pad_compliance_m = 0.001", "", "contact.pad_compliance_m"),
        ("patch_rows = 3", "patch_rows = 0", "contact.patch_rows"),
        ("max_grip_force_n = 20.0", "max_grip_force_n = \"strong\"", "gripper.max_grip_force_n"),
        ("jaw_depth_m = 0.045", "jaw_depth_m = 0.001", "gripper.jaw_depth_m"),
        // every config loader refuses unknown keys: a misspelt key is named, not ignored
        ("jaw_depth_m = 0.045", "jaw_depth_m = 0.045\njaw_dept_m = 0.05", "gripper.jaw_dept_m"),
        ("[lift]", "[lifts]\nx = 1\n[lift]", "lifts"),
    ];
    for (from, to, field) in cases {
        assert!(text.contains(from), "{from}");
        let broken = text.replace(from, to);
        match GripperConfig::parse(&broken, file) {
            Err(e @ Error::InvalidConfig { .. }) => {
                let Error::InvalidConfig { file: f, field: got, .. } = &e else { unreachable!() };
                assert_eq!(f, file);
                assert_eq!(got, field);
                let msg = e.to_string();
                assert!(msg.contains("test-gripper.toml") && msg.contains(field), "{msg}");
            }
            other => panic!("{field}: expected InvalidConfig, got {other:?}"),
        }
    }
    assert!(matches!(GripperConfig::parse("not = [toml", file), Err(Error::InvalidConfig { .. })));
    assert!(matches!(GripperConfig::load("/nonexistent/gripper.toml"), Err(Error::ConfigRead { .. })));
}

#[test]
fn repository_config_loads() {
    let g = gripper();
    assert_eq!(g.max_opening_m, 0.08);
    assert_eq!((g.patch_rows, g.patch_cols), (3, 3));
    assert_eq!(g.max_grip_force_n, 20.0);
}

#[test]
fn pad_friction_is_optional_and_the_descriptor_follows_the_file() {
    // issue 19: the gripper descriptor g, in wrench::gripper::DESCRIPTOR order
    let g = gripper();
    assert_eq!(g.pad_friction, wrench::gripper::DEFAULT_PAD_FRICTION);
    assert_eq!(g.descriptor(), [0.08, 0.022, 0.018, 0.045, 20.0, 0.1]);
    assert_eq!(wrench::gripper::DESCRIPTOR[5], "pad_friction");
    let text = config_text().replace("max_grip_force_n = 20.0", "max_grip_force_n = 20.0\npad_friction = 0.8");
    let rubber = GripperConfig::parse(&text, Path::new("rubber.toml")).unwrap();
    assert_eq!(rubber.descriptor()[5], 0.8);
    let bad = config_text().replace("max_grip_force_n = 20.0", "max_grip_force_n = 20.0\npad_friction = -1");
    match GripperConfig::parse(&bad, Path::new("bad.toml")) {
        Err(Error::InvalidConfig { field, .. }) => assert_eq!(field, "gripper.pad_friction"),
        other => panic!("{other:?}"),
    }
}
