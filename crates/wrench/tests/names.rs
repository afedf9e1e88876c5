//! Names, choices and checks the Python bindings used to spell out themselves:
//! the miss codes and their names, the bounding-box fit chosen by name, the
//! patch-grid override of a gripper, the lengths of principal-angle vectors.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use common::*;
use wrench::*;

#[test]
fn miss_codes_and_names() {
    assert_eq!(MISS_CODE_NAMES[0], "contact");
    for (i, m) in Miss::ALL.iter().enumerate() {
        assert_eq!(usize::from(m.code()), i + 1);
        assert_eq!(Miss::from_code(m.code()), Some(*m));
        assert_eq!(m.name(), MISS_CODE_NAMES[i + 1]);
    }
    assert_eq!(Miss::from_code(0), None);
    assert_eq!(Miss::from_code(6), None);
    assert_eq!(Miss::PalmCollision.name(), "palm_collision");
    assert_eq!(Miss::NoContact { jaw: Jaw::Negative }.name(), "no_contact_negative_jaw");
    assert_eq!((Jaw::Negative.index(), Jaw::Positive.index()), (0, 1));
}

#[test]
fn obb_fit_by_name() {
    let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [1.0, 2.0, 3.0]];
    for (name, fit) in [("best", ObbFit::Best), ("pca", ObbFit::Pca), ("refined", ObbFit::Refined)] {
        let f: ObbFit = name.parse().unwrap();
        assert_eq!(f, fit);
        assert_eq!(f.as_str(), name);
        let obb = f.fit(&pts).unwrap();
        match f {
            ObbFit::Pca => assert_eq!(obb.method, ObbMethod::ParryPca),
            ObbFit::Refined => assert_eq!(obb.method, ObbMethod::RefinedPca),
            ObbFit::Best => assert_eq!(obb, fit_obb(&pts).unwrap()),
        }
    }
    let e = "tightest".parse::<ObbFit>().unwrap_err();
    assert!(matches!(&e, Error::UnknownObbFit { name } if name == "tightest"), "{e}");
    assert_eq!(ObbMethod::ParryPca.as_str(), "parry_pca");
    assert_eq!(ObbMethod::RefinedPca.to_string(), "refined_pca");
}

#[test]
fn with_patch_checks_the_grid() {
    let g = gripper();
    let h = g.with_patch(Some(1), None).unwrap();
    assert_eq!((h.patch_rows, h.patch_cols), (1, g.patch_cols));
    assert_eq!(g.with_patch(None, None).unwrap(), g);
    for (rows, cols, field) in
        [(Some(0), None, "contact.patch_rows"), (None, Some(gripper::MAX_PATCH_SIDE + 1), "contact.patch_cols")]
    {
        match g.with_patch(rows, cols) {
            Err(Error::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("expected InvalidConfig, got {other:?}"),
        }
    }
}

#[test]
fn principal_angles_refuse_vectors_of_two_lengths() {
    let r = principal_angles(&[vec![1.0, 0.0, 0.0]], &[vec![1.0, 0.0]]);
    assert!(matches!(r, Err(Error::ShapeMismatch { expected: 3, found: 2, .. })), "{r:?}");
}
