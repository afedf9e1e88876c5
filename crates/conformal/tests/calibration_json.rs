//! `calibration.json` (docs/conformal.md, "`calibration.json`"): format and typed errors naming file and field.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: panics are failures

use std::path::Path;

use conformal::{Calibration, Error, Protocol};

fn field_error(text: &str) -> (String, String) {
    match Calibration::from_json_str(text, "bundle/calibration.json") {
        Err(Error::CalibrationField { path, field, reason }) => {
            assert_eq!(path, Path::new("bundle/calibration.json"));
            (field, reason)
        }
        other => panic!("expected a field error for {text}, got {other:?}"),
    }
}

#[test]
fn writes_the_design_fields() {
    let cal =
        Calibration::from_scores(Protocol::OnePerScene, vec![0.3, 0.1, 0.2, 0.7, 0.05, 0.6, 0.4, 0.9, 0.8, 0.15], 0.1)
            .unwrap()
            .with_seed(Some(42))
            .with_bundle_hash(Some("sha256:00ff".into()));
    let v: serde_json::Value = serde_json::from_str(&cal.to_json_string()).unwrap();
    assert_eq!(v["alpha"], 0.1);
    assert_eq!(v["protocol"], "one-per-scene");
    assert_eq!(v["descriptive"], false);
    assert_eq!(v["n"], 10);
    assert_eq!(v["bundle_hash"], "sha256:00ff");
    assert_eq!(v["seed"], 42);
    let scores: Vec<f64> = v["scores"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert_eq!(scores, vec![0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8, 0.9]);

    let all = Calibration::from_scores(Protocol::AllPairs, vec![0.5; 20], 0.1).unwrap();
    let v: serde_json::Value = serde_json::from_str(&all.to_json_string()).unwrap();
    assert_eq!(v["protocol"], "all-pairs");
    assert_eq!(v["descriptive"], true);
    assert_eq!(v["bundle_hash"], serde_json::Value::Null);

    let sel = Calibration::from_scores(
        Protocol::SelectedAction,
        vec![f64::NEG_INFINITY, 0.5, 0.2, 0.9, 0.3, 0.1, 0.4, 0.6, 0.7, 0.8],
        0.1,
    )
    .unwrap();
    let text = sel.to_json_string();
    assert!(text.contains(r#""scores":["-inf",0.1,"#), "{text}");
    assert_eq!(Calibration::from_json_str(&text, "x").unwrap(), sel);
}

#[test]
fn minimal_file_reads() {
    let cal = Calibration::from_json_str(
        r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 4, "scores": [0.1, 0.2, 0.3, 0.4]}"#,
        "c.json",
    )
    .unwrap();
    assert_eq!(cal.n(), 4);
    assert_eq!(cal.rank(), 4); // ceil(5 * 0.8)
    assert_eq!(cal.q_hat(), 0.4);
    assert_eq!(cal.bundle_hash(), None);
    assert_eq!(cal.seed(), None);
}

#[test]
fn field_errors_name_the_field() {
    let ok = r#""protocol": "one-per-scene", "n": 4, "scores": [0.1, 0.2, 0.3, 0.4]"#;
    let cases = [
        (format!(r#"{{{ok}}}"#), "alpha"),
        (format!(r#"{{"alpha": "0.1", {ok}}}"#), "alpha"),
        (format!(r#"{{"alpha": 1.5, {ok}}}"#), "alpha"),
        (r#"{"alpha": 0.2, "n": 4, "scores": [0.1, 0.2, 0.3, 0.4]}"#.to_string(), "protocol"),
        (r#"{"alpha": 0.2, "protocol": "pairs", "n": 4, "scores": [0.1, 0.2, 0.3, 0.4]}"#.to_string(), "protocol"),
        (r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": -4, "scores": [0.1, 0.2, 0.3, 0.4]}"#.to_string(), "n"),
        (
            r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 5, "scores": [0.1, 0.2, 0.3, 0.4]}"#.to_string(),
            "scores",
        ),
        (r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 4, "scores": 7}"#.to_string(), "scores"),
        (
            r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 4, "scores": [0.1, 0.3, 0.2, 0.4]}"#.to_string(),
            "scores[2]",
        ),
        (
            r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 4, "scores": [0.1, 0.2, null, 0.4]}"#.to_string(),
            "scores[2]",
        ),
        (
            r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 4, "scores": ["-inf", 0.2, 0.3, 0.4]}"#.to_string(),
            "scores[0]",
        ),
        (r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 3, "scores": [0.1, 0.2, 0.3]}"#.to_string(), "n"),
        (r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 0, "scores": []}"#.to_string(), "n"),
        (format!(r#"{{"alpha": 0.2, {ok}, "bundle_hash": 3}}"#), "bundle_hash"),
        (format!(r#"{{"alpha": 0.2, {ok}, "seed": -1}}"#), "seed"),
        (format!(r#"{{"alpha": 0.2, {ok}, "descriptive": true}}"#), "descriptive"),
        ("[1, 2]".to_string(), "(root)"),
    ];
    for (text, field) in cases {
        let (got, reason) = field_error(&text);
        assert_eq!(got, field, "{text}: {reason}");
    }
    // The refusal rule applies to files too: n = 3 cannot support alpha = 0.2.
    let (_, reason) = field_error(r#"{"alpha": 0.2, "protocol": "one-per-scene", "n": 3, "scores": [0.1, 0.2, 0.3]}"#);
    assert!(reason.contains("needs n >= ceil(1/alpha - 1) = 4"), "{reason}");
}

#[test]
fn io_and_json_errors_name_the_file() {
    let missing = Path::new("/nonexistent/dir/calibration.json");
    match Calibration::read_json(missing) {
        Err(Error::CalibrationIo { path, .. }) => assert_eq!(path, missing),
        other => panic!("{other:?}"),
    }
    match Calibration::from_json_str("{not json", "b/calibration.json") {
        Err(e @ Error::CalibrationJson { .. }) => {
            assert!(e.to_string().contains("b/calibration.json"));
        }
        other => panic!("{other:?}"),
    }
    let cal = Calibration::from_scores(Protocol::OnePerScene, vec![0.5; 10], 0.1).unwrap();
    assert!(matches!(cal.write_json(missing), Err(Error::CalibrationIo { .. })));
}
