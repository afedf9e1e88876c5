//! The action chart: the rotation enters the head through a continuous map.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::f64::consts::PI;

use outcome_head::tta::{HeadProbe, ProbeLikelihood};
use outcome_head::{ActionFeatures, Head, Outcome};

/// Axis-angle (principal branch, angle in [0, pi]) of Rz(yaw) Ry(pitch) Rx(pi),
/// a top-down grasp (gripper z onto world -z), computed in f64 through the
/// quaternion qz(yaw) qy(pitch) qx(pi), whose scalar part is
/// sin(pitch/2) sin(yaw/2): the axis flips as the pitch crosses 0.
fn top_down(yaw: f64, pitch: f64) -> [f64; 3] {
    let (cy, sy) = ((yaw / 2.0).cos(), (yaw / 2.0).sin());
    let (cp, sp) = ((pitch / 2.0).cos(), (pitch / 2.0).sin());
    let (mut w, mut v) = (sy * sp, [cy * cp, sy * cp, -cy * sp]);
    if w < 0.0 {
        w = -w;
        v = v.map(|x| -x);
    }
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let theta = 2.0 * n.atan2(w);
    v.map(|x| theta * x / n)
}

/// A grasp with rotation `r` at a fixed translation and width.
fn action(r: [f64; 3]) -> Vec<f32> {
    vec![0.05, -0.02, 0.11, r[0] as f32, r[1] as f32, r[2] as f32, 0.04]
}

fn features(chart: ActionFeatures, a: &[f32]) -> Vec<f32> {
    let mut f = vec![0.0; chart.dim()];
    chart.map(a, &mut f);
    f
}

/// Largest absolute difference.
fn dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Euclidean distance.
fn norm(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// The pairs of grasps across the branch cut: pitch +1e-6 vs -1e-6 at a
/// fixed yaw (rotations 2e-6 rad apart), the two representatives +-pi n of
/// one exact top-down grasp (the same rotation), and (pi - 5e-5) n vs
/// -(pi - 5e-5) n (rotations 1e-4 rad apart).
fn pairs() -> Vec<(Vec<f32>, Vec<f32>)> {
    let mut out = Vec::new();
    for yaw in [0.7, -1.3, PI / 2.0 - 1e-3] {
        out.push((action(top_down(yaw, 1e-6)), action(top_down(yaw, -1e-6))));
    }
    for yaw in [0.3_f64, -1.1] {
        let n = [(yaw / 2.0).cos(), (yaw / 2.0).sin(), 0.0];
        for angle in [PI, PI - 5e-5] {
            out.push((action(n.map(|x| angle * x)), action(n.map(|x| -angle * x))));
        }
    }
    out
}

/// Named regression `rotation_chart_continuous`; paper "Spaces, Kernels, and
/// the Generative Model", Eq. action: r_a is the axis-angle vector on a fixed
/// local logarithm branch, and every top-down grasp has angle pi, on the
/// branch cut of the principal logarithm. Grasps whose rotations differ by at
/// most 1e-4 rad across the cut get `rot6d` features within 1e-3 (Euclidean),
/// while their `axis_angle` features (the raw r_a) are about 2 pi apart; the rot6d golden
/// head scores them alike and its probe likelihood has nearly the same value
/// and gradient in z.
#[test]
fn rotation_chart_continuous() {
    let head = Head::load(common::golden("d32-rot6d")).unwrap();
    assert_eq!(head.action_features(), ActionFeatures::Rot6d);
    let d = head.latent_dim();
    let z: Vec<f32> = (0..3 * d).map(|i| ((i * 37 % 17) as f32 - 8.0) * 0.15).collect();
    let outcome = Outcome { success: true, margin: 0.01, slip: 0.002 };
    for (a, b) in pairs() {
        let (fa, fb) = (features(ActionFeatures::Rot6d, &a), features(ActionFeatures::Rot6d, &b));
        assert!(norm(&fa, &fb) < 1e-3, "rot6d features {fa:?} vs {fb:?}");
        let (ra, rb) = (features(ActionFeatures::AxisAngle, &a), features(ActionFeatures::AxisAngle, &b));
        assert!(norm(&ra, &rb) > 6.0, "axis_angle features {ra:?} vs {rb:?} should be far apart");
        // Third column: gripper z onto world -z up to the small pitch.
        assert!((fa[8] + 1.0).abs() < 1e-6, "{fa:?}");

        let (oa, ob) = (head.forward_vec(&z, 3, &a, 1).unwrap(), head.forward_vec(&z, 3, &b, 1).unwrap());
        assert!(dist(&oa, &ob) < 1e-3, "outputs {oa:?} vs {ob:?}");

        let (mut nll_a, mut nll_b) = (vec![0.0; 3], vec![0.0; 3]);
        let (mut g_a, mut g_b) = (vec![0.0; 3 * d], vec![0.0; 3 * d]);
        HeadProbe::new(&head, &a, outcome).unwrap().nll_grad(&z, 3, &mut nll_a, &mut g_a);
        HeadProbe::new(&head, &b, outcome).unwrap().nll_grad(&z, 3, &mut nll_b, &mut g_b);
        for (x, y) in nll_a.iter().zip(&nll_b) {
            assert!((x - y).abs() < 1e-2, "nll {x} vs {y}");
        }
        assert!(dist(&g_a, &g_b) < 1e-2 * (1.0 + g_a.iter().fold(0.0_f32, |m, g| m.max(g.abs()))));
    }
}

/// The rot6d features equal the matrix columns of the rotation built by
/// composition (Rz(yaw) Ry(pitch) Rx(pi) applied to e_1 and e_3), for
/// top-down grasps with yaw in [-pi/2, pi/2] and small pitch.
#[test]
fn rot6d_features_are_the_rotation_columns() {
    for yaw in [-PI / 2.0, -0.8, 0.0, 0.4, PI / 2.0] {
        for pitch in [-0.05, -1e-6, 0.0, 1e-6, 0.05] {
            let (cy, sy, cp, sp) = (yaw.cos(), yaw.sin(), f64::cos(pitch), f64::sin(pitch));
            // Rz Ry Rx(pi): e_1 -> Rz Ry e_1, e_3 -> -Rz Ry e_3.
            let c1 = [cy * cp, sy * cp, -sp];
            let c3 = [-cy * sp, -sy * sp, -cp];
            let f = features(ActionFeatures::Rot6d, &action(top_down(yaw, pitch)));
            for i in 0..3 {
                assert!((f[3 + i] as f64 - c1[i]).abs() < 1e-6, "yaw {yaw} pitch {pitch}: {f:?}");
                assert!((f[6 + i] as f64 - c3[i]).abs() < 1e-6, "yaw {yaw} pitch {pitch}: {f:?}");
            }
            assert_eq!((f[0], f[1], f[2], f[9]), (0.05, -0.02, 0.11, 0.04));
        }
    }
}

/// Old bundles: a head.json without `action_features` is axis_angle.
#[test]
fn head_json_without_the_field_is_axis_angle() {
    for case in ["d16-default", "d32-default", "d64-default", "d32-layers"] {
        let dir = common::golden(case);
        let text = std::fs::read_to_string(dir.join("head.json")).unwrap();
        assert!(!text.contains("action_features"), "{case}: the committed vector predates the field");
        let head = Head::load(&dir).unwrap();
        assert_eq!(head.action_features(), ActionFeatures::AxisAngle);
        assert_eq!(head.spec().action_features, "axis_angle");
    }
}
