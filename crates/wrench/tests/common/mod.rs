//! Helpers shared by the integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use wrench::*;

pub fn gripper() -> GripperConfig {
    GripperConfig::load(GripperConfig::repository_default_path()).expect("configs/gripper.toml")
}

/// State vector of a box at `t` with orientation `r`, half-extents `e`.
pub fn state(t: [f64; 3], r: [f64; 3], e: [f64; 3], mu: f64, m: f64, c: [f64; 3]) -> [f64; 14] {
    [t[0], t[1], t[2], r[0], r[1], r[2], e[0].ln(), e[1].ln(), e[2].ln(), mu.ln(), m.ln(), c[0], c[1], c[2]]
}

/// Side grasp closing along world x, approaching along world +y (gripper
/// y = world -z), centred at `t`.
pub fn side_grasp(t: [f64; 3], w: f64) -> [f64; 7] {
    [t[0], t[1], t[2], -std::f64::consts::FRAC_PI_2, 0.0, 0.0, w]
}

pub fn label(x: &[f64; 14], a: &[f64; 7], g: &GripperConfig) -> GraspLabel {
    match evaluate_vectors(x, a, g).expect("valid input") {
        GraspEvaluation::Grasp(l) => l,
        GraspEvaluation::Miss(m) => panic!("unexpected miss {m:?}"),
    }
}

pub fn basis_of(x: &[f64; 14], a: &[f64; 7], g: &GripperConfig) -> Vec<wrench::wrench_space::ContactWrenchBasis> {
    let s = ObjectState::from_vector(x).expect("state");
    let act = GraspAction::from_vector(a).expect("action");
    let GraspContacts::Touch(c) = grasp_contacts(&s, &act, g).expect("contacts") else { panic!("miss") };
    wrench::wrench_space::contact_bases(&c, &s)
}
