//! Every way a bundle can be wrong gives its own error variant, naming the
//! file and the tensor or field (docs/training.md, "Bundle").

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::HashMap;
use std::fs;
use std::path::Path;

use outcome_head::{Error, Head};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

/// Rewrites head.safetensors through `edit` on (name, dtype, shape, bytes).
fn rewrite_weights(dir: &Path, edit: impl Fn(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>)) {
    let path = dir.join("head.safetensors");
    let bytes = fs::read(&path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<_> =
        st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
    edit(&mut tensors);
    let views: Vec<(String, TensorView<'_>)> =
        tensors.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    let out = safetensors::serialize(views, None::<HashMap<String, String>>).unwrap();
    fs::write(&path, out).unwrap();
    common::rehash(dir, "head.safetensors");
}

fn load_err(dir: &Path) -> Error {
    Head::load(dir).expect_err("bundle must be refused")
}

#[test]
fn missing_tensor() {
    let dir = common::scratch_copy("d16-default");
    rewrite_weights(&dir, |t| t.retain(|(n, ..)| n != "trunk.1.bias"));
    match load_err(&dir) {
        Error::MissingTensor { tensor, file } => {
            assert_eq!(tensor, "trunk.1.bias");
            assert!(file.ends_with("head.safetensors"));
        }
        e => panic!("wrong error: {e}"),
    }
}

#[test]
fn wrong_shape() {
    let dir = common::scratch_copy("d16-default");
    rewrite_weights(&dir, |t| {
        let entry = t.iter_mut().find(|(n, ..)| n == "film.gamma.weight").unwrap();
        entry.2 = vec![16, 256];
    });
    match load_err(&dir) {
        Error::ShapeMismatch { tensor, expected, found, .. } => {
            assert_eq!(tensor, "film.gamma.weight");
            assert_eq!(expected, vec![256, 16]);
            assert_eq!(found, vec![16, 256]);
        }
        e => panic!("wrong error: {e}"),
    }
}

#[test]
fn wrong_dtype() {
    let dir = common::scratch_copy("d16-default");
    rewrite_weights(&dir, |t| {
        let entry = t.iter_mut().find(|(n, ..)| n == "out.bias").unwrap();
        entry.1 = Dtype::I32;
    });
    match load_err(&dir) {
        Error::DtypeMismatch { tensor, found, .. } => {
            assert_eq!(tensor, "out.bias");
            assert_eq!(found, "I32");
        }
        e => panic!("wrong error: {e}"),
    }
}

#[test]
fn truncated_file() {
    let dir = common::scratch_copy("d16-default");
    let path = dir.join("head.safetensors");
    let bytes = fs::read(&path).unwrap();
    fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    common::rehash(&dir, "head.safetensors");
    assert!(matches!(load_err(&dir), Error::Safetensors { .. }));
}

#[test]
fn unknown_schema_version() {
    let dir = common::scratch_copy("d16-default");
    let path = dir.join("head.json");
    let mut spec: serde_json::Value = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
    spec["schema_version"] = serde_json::json!(2);
    fs::write(&path, serde_json::to_vec(&spec).unwrap()).unwrap();
    common::rehash(&dir, "head.json");
    match load_err(&dir) {
        Error::SchemaVersion { found, supported, .. } => assert_eq!((found, supported), (2, 1)),
        e => panic!("wrong error: {e}"),
    }
}

#[test]
fn non_finite_weights() {
    let dir = common::scratch_copy("d16-default");
    rewrite_weights(&dir, |t| {
        let entry = t.iter_mut().find(|(n, ..)| n == "trunk.0.weight").unwrap();
        entry.3[12..16].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    match load_err(&dir) {
        Error::NonFiniteWeight { tensor, index, .. } => assert_eq!((tensor.as_str(), index), ("trunk.0.weight", 3)),
        e => panic!("wrong error: {e}"),
    }
}

#[test]
fn hash_mismatch_with_manifest() {
    let dir = common::scratch_copy("d16-default");
    let path = dir.join("head.safetensors");
    let mut bytes = fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    fs::write(&path, bytes).unwrap();
    match load_err(&dir) {
        Error::HashMismatch { file, .. } => assert!(file.ends_with("head.safetensors")),
        e => panic!("wrong error: {e}"),
    }
}

#[test]
fn unexpected_tensor_and_invalid_field_and_missing_file() {
    let dir = common::scratch_copy("d16-default");
    rewrite_weights(&dir, |t| t.push(("extra.weight".into(), Dtype::F32, vec![1], vec![0; 4])));
    assert!(matches!(load_err(&dir), Error::UnexpectedTensor { tensor, .. } if tensor == "extra.weight"));

    let dir = common::scratch_copy("d16-default");
    let path = dir.join("head.json");
    let mut spec: serde_json::Value = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
    spec["action_std"][3] = serde_json::json!(0.0);
    fs::write(&path, serde_json::to_vec(&spec).unwrap()).unwrap();
    common::rehash(&dir, "head.json");
    assert!(matches!(load_err(&dir), Error::InvalidField { field, .. } if field == "action_std"));

    let dir = common::scratch_copy("d16-default");
    fs::remove_file(dir.join("manifest.json")).unwrap();
    assert!(matches!(load_err(&dir), Error::Io { file, .. } if file.ends_with("manifest.json")));
}

#[test]
fn bad_inputs_are_typed_errors() {
    let head = Head::load(common::golden("d16-default")).unwrap();
    assert!(matches!(head.forward_vec(&[0.0; 15], 1, &[0.0; 7], 1), Err(Error::InputShape { name: "z", .. })));
    let mut z = vec![0.0; 16];
    z[4] = f32::INFINITY;
    assert!(matches!(head.forward_vec(&z, 1, &[0.0; 7], 1), Err(Error::NonFiniteInput { name: "z", index: 4 })));
    assert!(matches!(
        head.mixture(&[0.0; 16], &[0.0; 15], &[0.0; 7], 4, 1, 1),
        Err(Error::InputShape { name: "logvar", .. })
    ));
}

/// Rewrites one field of head.json (re-hashed into the manifest).
fn set_field(dir: &Path, field: &str, value: serde_json::Value) {
    let path = dir.join("head.json");
    let mut spec: serde_json::Value = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
    spec[field] = value;
    fs::write(&path, serde_json::to_vec(&spec).unwrap()).unwrap();
    common::rehash(dir, "head.json");
}

#[test]
fn unknown_action_chart_is_refused_naming_file_and_field() {
    let dir = common::scratch_copy("d32-rot6d");
    set_field(&dir, "action_features", serde_json::json!("quaternion"));
    match load_err(&dir) {
        Error::InvalidField { file, field, message } => {
            assert!(file.ends_with("head.json"), "{}", file.display());
            assert_eq!(field, "action_features");
            assert!(message.contains("quaternion") && message.contains("rot6d"), "{message}");
        }
        e => panic!("wrong error: {e}"),
    }
    set_field(&dir, "action_features", serde_json::json!(6));
    assert!(matches!(load_err(&dir), Error::Json { .. }));
}

#[test]
fn normalisation_must_have_the_chart_s_feature_count() {
    // A rot6d head.json with 7-value normalisation (the axis_angle count).
    let dir = common::scratch_copy("d32-rot6d");
    set_field(&dir, "action_mean", serde_json::json!(vec![0.0; 7]));
    match load_err(&dir) {
        Error::InvalidField { field, message, .. } => {
            assert_eq!(field, "action_mean");
            assert!(message.contains("10"), "{message}");
        }
        e => panic!("wrong error: {e}"),
    }
    // An axis_angle head relabelled rot6d: the first action layer has 7 inputs, not 10.
    let dir = common::scratch_copy("d16-default");
    set_field(&dir, "action_features", serde_json::json!("rot6d"));
    set_field(&dir, "action_mean", serde_json::json!(vec![0.0; 10]));
    set_field(&dir, "action_std", serde_json::json!(vec![1.0; 10]));
    match load_err(&dir) {
        Error::ShapeMismatch { tensor, expected, found, .. } => {
            assert_eq!(tensor, "action.0.weight");
            assert_eq!((expected, found), (vec![256, 10], vec![256, 7]));
        }
        e => panic!("wrong error: {e}"),
    }
}
