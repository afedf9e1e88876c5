//! Closed-form cases of the analytic tier.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use common::*;
use proptest::prelude::*;
use wrench::quality::{N_DIRECTIONS, N_QUASI_UNIFORM, directions, support_function};
use wrench::*;

const E: [f64; 3] = [0.03, 0.02, 0.05];

fn centred() -> ([f64; 14], [f64; 7]) {
    (state([0.4, -0.1, 0.05], [0.0; 3], E, 0.5, 0.3, [0.0; 3]), side_grasp([0.4, -0.1, 0.05], 0.075))
}

#[test]
fn antipodal_through_centre_is_positive_and_symmetric() {
    let g = gripper();
    let (x, a) = centred();
    let l = label(&x, &a, &g);
    assert!(l.margin > 0.05, "margin {}", l.margin);
    assert!(l.success(), "0.3 kg with mu 0.5 and the repository gripper must hold: {l:?}");
    assert_eq!(l.slip_m, 0.0);

    // Mirror: approach from the other side (+pi/2 about x): same epsilon.
    let mut mirrored = a;
    mirrored[3] = std::f64::consts::FRAC_PI_2;
    let lm = label(&x, &mirrored, &g);
    assert!((lm.margin - l.margin).abs() < 1e-12, "{} vs {}", lm.margin, l.margin);

    // Swapping the jaws (closing axis reversed) changes nothing either.
    let swapped_rot = rotation_from_axis_angle([0.0, 0.0, std::f64::consts::PI]);
    let base = rotation_from_axis_angle([a[3], a[4], a[5]]);
    let r = (base * swapped_rot).to_scaled_axis();
    let swapped = [a[0], a[1], a[2], r.x, r.y, r.z, a[6]];
    let ls = label(&x, &swapped, &g);
    assert!((ls.margin - l.margin).abs() < 1e-12);

    // Closed form: the largest force along +y (world) per unit normal force
    // is mu (one cone edge points along +y with tangential part mu), and
    // +e_fy is direction N_QUASI_UNIFORM + 2 of the set.
    let h = support_function(&basis_of(&x, &a, &g));
    assert!((h[N_QUASI_UNIFORM + 2] - 0.5).abs() < 1e-12, "{}", h[N_QUASI_UNIFORM + 2]);
    // and the squeeze axis: +-x force per unit normal force is 1 (a pad's
    // normal) -- the cone edges have normal component exactly 1.
    assert!((h[N_QUASI_UNIFORM] - 1.0).abs() < 1e-12);
    assert!((h[N_QUASI_UNIFORM + 1] - 1.0).abs() < 1e-12);
    assert!(l.margin <= 0.5 + 1e-12, "epsilon is at most h(+e_fy) = mu");
}

#[test]
fn explicit_cone_edges_match_the_closed_form_support() {
    let g = gripper();
    let (x, mut a) = centred();
    a[4] = 0.05; // tilt the grasp: an uneven patch
    a[1] += 0.004;
    let b = basis_of(&x, &a, &g);
    let w = wrench::wrench_space::primitive_wrenches(&b);
    assert_eq!(w.len(), 8 * b.len());
    let e1 = wrench::quality::epsilon(&b);
    let e2 = wrench::quality::epsilon_of_wrenches(&w);
    assert!((e1 - e2).abs() < 1e-12, "{e1} vs {e2}");
}

#[test]
fn com_moves_margin_and_mass_moves_only_success_and_slip() {
    let g = gripper();
    let (x, a) = centred();
    let mut off = x;
    off[13] = 0.04; // COM 4 cm above the grasp line
    let l0 = label(&x, &a, &g);
    let l1 = label(&off, &a, &g);
    assert!((l1.margin - l0.margin).abs() > 1e-3, "COM moves the torque arms");
    assert!((l1.success_logit - l0.success_logit).abs() > 1e-3);
    // Mass enters only the success call and the slip estimate.
    let mut heavy = x;
    heavy[10] = 40.0f64.ln();
    let lh = label(&heavy, &a, &g);
    assert_eq!(lh.margin, l0.margin);
    assert!(!lh.success() && lh.slip_m > 0.0 && lh.slip_m <= g.lift_height_m);
    assert!(lh.success_logit < l0.success_logit);
}

#[test]
fn friction_to_zero_drives_epsilon_to_zero() {
    let g = gripper();
    let (x, a) = centred();
    let mut prev = f64::INFINITY;
    for mu in [0.3, 0.1, 1e-2, 1e-4, 1e-8, 1e-15] {
        let mut xm = x;
        xm[9] = f64::ln(mu);
        let l = label(&xm, &a, &g);
        assert!(l.margin < prev);
        assert!(l.margin <= 0.6 * mu, "epsilon {} at mu {mu}", l.margin);
        prev = l.margin;
    }
    assert!(prev <= 1e-15, "limit is <= 0, got {prev}");
    // The gravity call fails well before: no friction, no lift.
    let mut xm = x;
    xm[9] = f64::ln(1e-6);
    let l = label(&xm, &a, &g);
    assert!(!l.success() && (l.slip_m - g.lift_height_m).abs() < 1e-3);
}

/// Regression `two_jaw_not_degenerate` (docs/contracts.md; paper section "A
/// Two-Tier Physics Stack that Measures the Reconstruction Gap"): two hard
/// point contacts cannot resist torsion about the grasp axis, so a two-jaw
/// grasp modelled with one point per jaw has epsilon <= 0 for every grasp.
/// Each jaw must contribute a contact patch.
#[test]
fn two_jaw_not_degenerate() {
    let g = gripper();
    let (x, a) = centred();
    let patch = label(&x, &a, &g);
    assert!(patch.margin > 0.05, "patch contacts: epsilon {}", patch.margin);
    assert!(patch.contact_count >= 6);

    // The defect: one point per jaw.
    let mut point = g.clone();
    point.patch_rows = 1;
    point.patch_cols = 1;
    for mu in [0.3, 0.8, 2.0] {
        let mut xm = x;
        xm[9] = f64::ln(mu);
        let l = label(&xm, &a, &point);
        assert_eq!(l.contact_count, 2);
        assert!(l.margin <= 1e-12, "point contacts at mu {mu}: epsilon {}", l.margin);
    }
}

#[test]
fn misses_are_typed() {
    let g = gripper();
    let (x, a) = centred();
    let mut far = a;
    far[0] += 1.0;
    assert!(matches!(evaluate_vectors(&x, &far, &g).unwrap(), GraspEvaluation::Miss(Miss::NoContact { .. })));
    let mut narrow = a;
    narrow[6] = 0.04; // box is 0.06 wide along x
    assert!(matches!(evaluate_vectors(&x, &narrow, &g).unwrap(), GraspEvaluation::Miss(Miss::PadInsideObject { .. })));
    // A tall box grasped through its centre from above hits the palm.
    let tall = state([0.0; 3], [0.0; 3], [0.03, 0.03, 0.1], 0.5, 0.3, [0.0; 3]);
    let top = [0.0, 0.0, 0.0, std::f64::consts::PI, 0.0, 0.0, 0.075];
    assert_eq!(evaluate_vectors(&tall, &top, &g).unwrap(), GraspEvaluation::Miss(Miss::PalmCollision));
    assert_eq!(Miss::PalmCollision.code(), 5);
}

#[test]
fn direction_set_is_fixed_unit_and_antipodal() {
    let d = directions();
    assert_eq!(d.len(), N_DIRECTIONS);
    for (i, u) in d.iter().enumerate() {
        let n: f64 = u.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((n - 1.0).abs() < 1e-12);
        if i % 2 == 1 {
            for k in 0..6 {
                assert_eq!(u[k], -d[i - 1][k]);
            }
        }
    }
    for k in 0..6 {
        assert_eq!(d[N_QUASI_UNIFORM + 2 * k][k], 1.0);
    }
    // Quasi-uniform: no two directions closer than 35 degrees.
    let mut min_angle = f64::INFINITY;
    for i in 0..d.len() {
        for j in 0..i {
            let c: f64 = (0..6).map(|k| d[i][k] * d[j][k]).sum();
            min_angle = min_angle.min(c.clamp(-1.0, 1.0).acos());
        }
    }
    assert!(min_angle > 35f64.to_radians(), "min angle {}", min_angle.to_degrees());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Epsilon is invariant under a rigid motion of box and grasp together.
    #[test]
    fn epsilon_invariant_under_rigid_motion(
        tx in -1.0..1.0f64, ty in -1.0..1.0f64, tz in -1.0..1.0f64,
        rx in -2.0..2.0f64, ry in -2.0..2.0f64, rz in -2.0..2.0f64,
        tilt in -0.2..0.2f64, dy in -0.01..0.01f64, cz in -0.02..0.02f64,
    ) {
        let g = gripper();
        let (mut x, mut a) = centred();
        a[4] = tilt;
        a[2] += dy;
        x[13] = cz;
        let l0 = label(&x, &a, &g);
        let motion = parry3d_f64::math::Pose::from_parts(
            parry3d_f64::math::Vector::new(tx, ty, tz),
            rotation_from_axis_angle([rx, ry, rz]),
        );
        let s = ObjectState::from_vector(&x).unwrap();
        let act = GraspAction::from_vector(&a).unwrap();
        let s2 = ObjectState { world_from_box: motion * s.world_from_box, ..s };
        let a2 = GraspAction { world_from_gripper: motion * act.world_from_gripper, ..act };
        let l1 = evaluate(&s2, &a2, &g).unwrap().label().unwrap();
        prop_assert!((l1.margin - l0.margin).abs() < 1e-9, "{} vs {}", l1.margin, l0.margin);
        prop_assert_eq!(l1.contact_count, l0.contact_count);
    }
}
