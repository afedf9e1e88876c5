//! The head conditioned on a gripper descriptor g (issue 19; paper, "Learning Problem": a gripper
//! descriptor conditions the outcome head so that sufficiency is defined for a gripper family).
//! Golden vectors with g (tests/vectors/head/d32-gripper, written by PyTorch), the refusals with the
//! component named, and a head of one gripper (no `gripper` block) unchanged.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::fs;

use outcome_head::{Error, Head, HeadProbe, Outcome, TtaConfig};

const CASE: &str = "d32-gripper";
const TOL: f32 = 1e-5;

fn golden_gripper() -> (Head, Vec<f32>) {
    let dir = common::golden(CASE);
    let head = Head::load(&dir).unwrap();
    let io = common::read_f32(&dir.join("io.safetensors"));
    (head, io["gripper"].1.clone())
}

#[test]
fn forward_with_g_matches_torch() {
    let dir = common::golden(CASE);
    let (mut head, g) = golden_gripper();
    assert_eq!(head.spec().gripper_dim(), 6);
    assert_eq!(head.spec().input_dim(), 16);
    head.set_gripper(&g).unwrap();
    assert_eq!(head.gripper(), Some(g.as_slice()));
    let io = common::read_f32(&dir.join("io.safetensors"));
    let ((zs, z), (as_, a)) = (&io["z"], &io["actions"]);
    let out = head.forward_vec(z, zs[0], a, as_[0]).unwrap();
    let worst = out.iter().zip(&io["outputs"].1).map(|(x, y)| (x - y).abs()).fold(0.0_f32, f32::max);
    assert!(worst <= TOL, "worst |rust - torch| = {worst:e}");
}

#[test]
fn the_outputs_follow_g() {
    let dir = common::golden(CASE);
    let io = common::read_f32(&dir.join("io.safetensors"));
    let ((zs, z), (as_, a)) = (&io["z"], &io["actions"]);
    let (mut head, g) = golden_gripper();
    head.set_gripper(&g).unwrap();
    let base = head.forward_vec(z, zs[0], a, as_[0]).unwrap();
    let spec = head.spec().gripper.clone().unwrap();
    for c in 0..g.len() {
        let mut moved = g.clone();
        moved[c] = spec.max[c];
        head.set_gripper(&moved).unwrap();
        let out = head.forward_vec(z, zs[0], a, as_[0]).unwrap();
        let change = out.iter().zip(&base).map(|(x, y)| (x - y).abs()).fold(0.0_f32, f32::max);
        assert!(change > 1e-4, "component {} does not reach the outputs ({change:e})", spec.names[c]);
    }
}

#[test]
fn a_conditioned_head_refuses_to_score_without_g() {
    let (head, _) = golden_gripper();
    let err = head.forward_vec(&[0.0; 32], 1, &[0.0; 7], 1).unwrap_err();
    assert!(matches!(err, Error::Gripper { .. }), "{err}");
    assert!(err.to_string().contains("set_gripper"), "{err}");
    // the probe likelihood checks it too
    let probe = HeadProbe::new(&head, &[0.0; 7], Outcome { success: true, margin: 0.0, slip: 0.0 });
    assert!(matches!(probe, Err(Error::Gripper { .. })));
    let _ = TtaConfig::default();
}

#[test]
fn out_of_range_and_malformed_g_are_refused_naming_the_component() {
    let (mut head, g) = golden_gripper();
    let spec = head.spec().gripper.clone().unwrap();
    for c in [0, 4, 5] {
        let mut bad = g.clone();
        bad[c] = spec.max[c] + 1.0;
        let err = head.set_gripper(&bad).unwrap_err();
        match &err {
            Error::GripperOutOfRange { field, value, max, .. } => {
                assert_eq!(field, &spec.names[c]);
                assert_eq!((*value, *max), (bad[c], spec.max[c]));
            }
            other => panic!("{other}"),
        }
        assert!(err.to_string().contains(&spec.names[c]), "{err}");
    }
    let mut nan = g.clone();
    nan[2] = f32::NAN;
    assert!(matches!(head.set_gripper(&nan), Err(Error::GripperOutOfRange { field, .. }) if field == spec.names[2]));
    assert!(matches!(head.set_gripper(&g[..5]), Err(Error::InputShape { name: "gripper", .. })));
    assert!(head.gripper().is_none(), "a refused g leaves the head without one");
}

#[test]
fn a_head_of_one_gripper_takes_no_g() {
    let mut head = Head::load(common::golden("d32-rot6d")).unwrap();
    assert_eq!(head.spec().gripper_dim(), 0);
    assert!(head.spec().gripper.is_none());
    let err = head.set_gripper(&[0.05; 6]).unwrap_err();
    assert!(matches!(err, Error::Gripper { .. }), "{err}");
    assert!(head.forward_vec(&[0.0; 32], 1, &[0.0; 7], 1).is_ok());
}

#[test]
fn a_bad_gripper_block_is_refused_with_the_field() {
    type Edit = fn(&mut serde_json::Value);
    let edits: [(&str, Edit); 5] = [
        ("gripper.std", |v| v["gripper"]["std"][1] = serde_json::json!(0.0)),
        ("gripper.min", |v| v["gripper"]["min"][3] = serde_json::json!(9.0)),
        ("gripper.max", |v| v["gripper"]["max"].as_array_mut().unwrap().truncate(5)),
        ("gripper.names", |v| v["gripper"]["names"][1] = v["gripper"]["names"][0].clone()),
        ("gripper.mean", |v| v["gripper"]["mean"][0] = serde_json::json!("nan")),
    ];
    for (field, edit) in edits {
        let dir = common::scratch_copy(CASE);
        let path = dir.join("head.json");
        let mut v: serde_json::Value = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
        edit(&mut v);
        fs::write(&path, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
        common::rehash(&dir, "head.json");
        let err = Head::load(&dir).unwrap_err();
        let text = err.to_string();
        assert!(text.contains(field) || matches!(err, Error::Json { .. }), "{field}: {text}");
        if field != "gripper.mean" {
            assert!(text.contains(field), "{field}: {text}");
        }
    }
}
