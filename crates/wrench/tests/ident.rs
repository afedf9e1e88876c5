//! Finite-probe identifiability: Jacobian, rank, kernel, principal angles.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use common::*;
use wrench::ident::{DEFAULT_RANK_TOLERANCE, JacobianOptions};
use wrench::*;

/// A linear probe map `x -> A x` with a known kernel.
struct Linear {
    a: Vec<Vec<f64>>,
}

impl ProbeMap for Linear {
    fn state_dim(&self) -> usize {
        self.a[0].len()
    }
    fn evaluate(&mut self, x: &[f64]) -> Result<Vec<f64>, Error> {
        Ok(self.a.iter().map(|r| r.iter().zip(x).map(|(a, b)| a * b).sum()).collect())
    }
}

#[test]
fn linear_map_has_exact_jacobian_and_kernel() {
    let mut m = Linear { a: vec![vec![1.0, 2.0, 0.0, 0.0], vec![0.0, 0.0, 1.0, 0.0]] };
    let (j, rk) = identifiability(&mut m, &[0.3, -2.0, 5.0, 1.0], &JacobianOptions::default(), 1e-6).unwrap();
    for (r, row) in m.a.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            assert!((j.get(r, c) - v).abs() < 1e-8);
        }
    }
    assert_eq!(rk.rank, 2);
    assert_eq!(rk.kernel.len(), 2);
    assert_eq!(rk.singular_values.len(), 4);
    // Kernel = span{(2, -1, 0, 0), (0, 0, 0, 1)}.
    let expected = vec![vec![2.0, -1.0, 0.0, 0.0], vec![0.0, 0.0, 0.0, 1.0]];
    let angles = principal_angles(&rk.kernel, &expected).unwrap();
    assert!(angles.iter().all(|a| *a < 1e-7), "{angles:?}");
    // Orthonormal basis.
    for (i, u) in rk.kernel.iter().enumerate() {
        for (k, v) in rk.kernel.iter().enumerate() {
            let d: f64 = u.iter().zip(v).map(|(a, b)| a * b).sum();
            assert!((d - if i == k { 1.0 } else { 0.0 }).abs() < 1e-12);
        }
    }
}

#[test]
fn principal_angles_closed_form() {
    // The x-y plane and the plane spanned by x and (0, cos t, sin t): angles 0 and t.
    let t: f64 = 0.3;
    let a = vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0]];
    let b = vec![vec![2.0, 0.0, 0.0], vec![0.0, t.cos(), t.sin()]];
    let ang = principal_angles(&a, &b).unwrap();
    assert_eq!(ang.len(), 2);
    assert!(ang[0].abs() < 1e-12 && (ang[1] - t).abs() < 1e-12, "{ang:?}");
    // A tiny angle keeps its accuracy (sine branch).
    let s = 1e-9;
    let ang = principal_angles(&[vec![1.0, 0.0]], &[vec![1.0, s]]).unwrap();
    assert!((ang[0] - s).abs() < 1e-18, "{ang:?}");
    // Orthogonal lines, and dimension = min of the two.
    let ang = principal_angles(&[vec![1.0, 0.0, 0.0]], &a[1..]).unwrap();
    assert!((ang[0] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert_eq!(principal_angles(&a, &[vec![0.0, 0.0, 1.0]]).unwrap().len(), 1);
}

#[test]
fn bad_options_and_outputs_are_typed() {
    let mut m = Linear { a: vec![vec![1.0, 0.0]] };
    let opts = JacobianOptions { relative_step: 0.0 };
    assert!(matches!(jacobian(&mut m, &[0.0, 0.0], &opts), Err(Error::InvalidOption { .. })));
    assert!(matches!(jacobian(&mut m, &[0.0], &JacobianOptions::default()), Err(Error::ShapeMismatch { .. })));
    assert!(matches!(
        jacobian(&mut m, &[f64::NAN, 0.0], &JacobianOptions::default()),
        Err(Error::NonFiniteState { index: 0, .. })
    ));
    let j = jacobian(&mut m, &[0.0, 0.0], &JacobianOptions::default()).unwrap();
    assert!(matches!(rank_and_kernel(&j, -1.0), Err(Error::InvalidOption { .. })));
    struct Nan;
    impl ProbeMap for Nan {
        fn state_dim(&self) -> usize {
            1
        }
        fn evaluate(&mut self, _x: &[f64]) -> Result<Vec<f64>, Error> {
            Ok(vec![f64::NAN])
        }
    }
    assert!(matches!(jacobian(&mut Nan, &[0.0], &JacobianOptions::default()), Err(Error::NonFiniteProbeOutput { .. })));
}

/// A cube (half-extent 3 cm, centre of mass on the closing axis) probed by
/// side grasps that all close along world x, at several offsets within the
/// face and several rolls about the closing axis. Symmetry puts five
/// directions in ker J_N:
/// (1) `t_x`: translating the cube along the closing axis changes nothing
///     (the jaws centre themselves; contacts and centre of mass move together);
/// (2) `r_x`: rotating it about that axis through its centre (which carries
///     the centre of mass) maps the grasped faces onto themselves and leaves
///     contacts, normals, centre of mass and gravity in place;
/// (3) `e_z^2 d(log e_y) - e_y^2 d(log e_z)` (here `d log e_y - d log e_z`):
///     the extents across the grasp enter only through `L = |e|`;
/// (4, 5) `t_y - c_y`, `t_z - c_z`: while the pads stay inside the grasped
///     faces, the box position matters only through the centre of mass, so
///     moving the box and moving its centre of mass back leaves the world
///     wrenches unchanged.
/// The test checks that these lie in the computed kernel (five principal
/// angles ~ 0 between their span and ker J_N), that the kernel basis is
/// orthonormal and annihilated by J_N, and that rank + nullity = 14.
#[test]
fn cube_kernel_contains_the_symmetry_directions() {
    // A 70 N hand (the repository's gripper grips with 20 N): the grip holds this 0.4 kg cube
    // with margin, so the quasi-static slip stays 0 and only the contact symmetries are tested.
    let mut g = gripper();
    g.max_grip_force_n = 70.0;
    let h = 0.03;
    let x = state([0.5, 0.1, 0.2], [0.0; 3], [h; 3], 0.6, 0.4, [0.007, 0.0, 0.0]);
    let mut probes = Vec::new();
    for (dy, dz, roll) in [(0.0, 0.0, 0.0), (0.006, 0.0, 0.2), (0.0, -0.008, -0.3), (-0.007, 0.004, 0.25)] {
        // Side grasp rolled about the closing axis (world x).
        let a = [0.5, 0.1 + dy, 0.2 + dz, -std::f64::consts::FRAC_PI_2 + roll, 0.0, 0.0, 0.075];
        probes.push(GraspAction::from_vector(&a).unwrap());
    }
    let mut map = AnalyticProbeMap::new(g, probes).unwrap();
    let (j, rk) = identifiability(&mut map, &x, &JacobianOptions::default(), DEFAULT_RANK_TOLERANCE).unwrap();
    assert_eq!((j.rows, j.cols), (12, 14));
    // Every probe touches: no all-zero (no-contact convention) margin row.
    for p in 0..4 {
        assert!((0..14).any(|c| j.get(3 * p, c) != 0.0), "probe {p} misses");
    }
    println!("singular values {:?}, rank {}", rk.singular_values, rk.rank);
    assert_eq!(rk.rank + rk.kernel.len(), 14);
    assert!((3..=9).contains(&rk.rank), "rank {}", rk.rank);
    let jn: f64 = j.data.iter().map(|v| v * v).sum::<f64>().sqrt();
    for k in &rk.kernel {
        for r in 0..j.rows {
            let d: f64 = (0..14).map(|c| j.get(r, c) * k[c]).sum();
            assert!(d.abs() <= 1e-6 * jn, "kernel vector not annihilated: {d}");
        }
    }
    let unit = |i: usize, jdx: Option<usize>| {
        let mut v = vec![0.0; 14];
        v[i] = 1.0;
        if let Some(jdx) = jdx {
            v[jdx] = -1.0;
        }
        v
    };
    let symmetric = [unit(0, None), unit(3, None), unit(7, Some(8)), unit(1, Some(12)), unit(2, Some(13))];
    for v in &symmetric {
        for r in 0..j.rows {
            let d: f64 = (0..14).map(|c| j.get(r, c) * v[c]).sum();
            assert!(d.abs() <= 1e-7 * jn, "symmetry direction moves output {r}: {d}");
        }
    }
    let angles = principal_angles(&rk.kernel, &symmetric).unwrap();
    assert_eq!(angles.len(), 5);
    assert!(angles.iter().all(|a| *a < 1e-6), "principal angles {angles:?}");
    // A direction that breaks the symmetry is not in the kernel: friction.
    let mu = unit(9, None);
    let a = principal_angles(&rk.kernel, &[mu]).unwrap();
    assert!(a[0] > 0.1, "log mu_f must be identifiable, angle {}", a[0]);
}
