//! The node's gripper (issue 19; paper, "Learning Problem": a gripper descriptor g conditions the
//! outcome head). A bundle whose head is conditioned on the gripper decides for the hand the node
//! config names: refused at start without one, with a gripper outside the head's family (the file
//! and the component named) or with a malformed gripper file; a bundle of one gripper refuses a
//! gripper. The resolved descriptor is logged in `/ob/config` and a replay decides with it, bit for
//! bit, without the gripper file.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};

use common::{config, fixture_dir, run_script};
use decision_node::log::read_log;
use decision_node::replay::replay;
use decision_node::{Bundle, Error};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The golden head conditioned on the gripper (tests/vectors/head/d32-gripper, d = 32) with the
/// tiny fixture's calibration.
fn gripper_bundle() -> Bundle {
    let cal = fixture_dir().join("calibration.json");
    Bundle::load(repo().join("tests/vectors/head/d32-gripper"), Some(&cal)).unwrap()
}

fn field_of(e: &Error) -> (PathBuf, String, String) {
    match e {
        Error::ConfigField { file, field, reason } => (file.clone(), field.clone(), reason.clone()),
        other => panic!("expected a config field error, got {other}"),
    }
}

#[test]
fn a_conditioned_bundle_needs_the_nodes_gripper() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("a.mcap"), 1);
    let err = gripper_bundle().apply_gripper(&mut cfg, Path::new("node.toml")).unwrap_err();
    let (file, field, reason) = field_of(&err);
    assert_eq!((file.as_path(), field.as_str()), (Path::new("node.toml"), "node.gripper"));
    assert!(reason.contains("conditioned on the gripper"), "{reason}");
}

#[test]
fn a_gripper_outside_the_family_is_refused_naming_the_component() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("a.mcap"), 1);
    let file = repo().join("configs/gripper.toml");
    cfg.node.gripper = file.clone();
    let err = gripper_bundle().apply_gripper(&mut cfg, Path::new("node.toml")).unwrap_err();
    let (got_file, field, reason) = field_of(&err);
    assert_eq!(got_file, file);
    // configs/gripper.toml's pad height (0.018 m) lies below this random family's range
    assert_eq!(field, "gripper.pad_height_m");
    assert!(reason.contains("outside the family") && reason.contains("head.json"), "{reason}");
    assert!(cfg.node.gripper_descriptor.is_none(), "a refused gripper is not recorded");

    let bad = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(&file).unwrap().replace("max_grip_force_n", "max_grip_force");
    std::fs::write(&bad, text).unwrap();
    cfg.node.gripper = bad.clone();
    let (got_file, field, reason) = field_of(&gripper_bundle().apply_gripper(&mut cfg, Path::new("n")).unwrap_err());
    assert_eq!((got_file, field.as_str()), (bad, "gripper"));
    assert!(reason.contains("max_grip_force"), "{reason}");
}

#[test]
fn a_bundle_of_one_gripper_refuses_a_gripper() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("a.mcap"), 1);
    cfg.node.gripper = repo().join("configs/gripper.toml");
    let err = common::bundle().apply_gripper(&mut cfg, Path::new("node.toml")).unwrap_err();
    let (_, field, reason) = field_of(&err);
    assert_eq!(field, "node.gripper");
    assert!(reason.contains("of one gripper"), "{reason}");
    let mut plain = config(&dir.path().join("b.mcap"), 1);
    common::bundle().apply_gripper(&mut plain, Path::new("node.toml")).unwrap();
    assert!(plain.node.gripper_descriptor.is_none());
}

#[test]
fn the_descriptor_is_logged_and_replays_without_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let mut b = gripper_bundle();
    let g = b.head.spec().gripper.clone().unwrap().mean;
    let mut cfg = config(&path, 1);
    cfg.node.gripper_descriptor = Some(g.clone());
    b.apply_gripper(&mut cfg, Path::new("node.toml")).unwrap();
    assert_eq!(b.head.gripper(), Some(g.as_slice()));
    let published = run_script(&b, cfg);
    assert!(published.len() > 20);
    let log = read_log(&path).unwrap();
    let logged = log.messages[0].json.pointer("/config/node/gripper_descriptor").cloned().unwrap();
    let logged: Vec<f32> = serde_json::from_value(logged).unwrap();
    assert_eq!(logged, g);
    for threads in [1, 2] {
        // a freshly loaded bundle (no gripper set): the replay takes g from the log
        let report = replay(&log, &gripper_bundle(), threads).unwrap();
        assert!(report.divergence.is_none(), "{}", report.divergence.unwrap());
        assert!(report.compared > 25);
    }
}
