//! `decision.tau_u`: a number, or `"bundle"` (the bundle's `sensing.json`,
//! written by `obtrain sense-threshold`, issue 15). The three cases: a number
//! is used as given; `"bundle"` with the file takes its `tau_u` and the
//! `/ob/config` record carries the resolved number; `"bundle"` without the
//! file is refused at start naming the file and the field. Also: a
//! `sensing.json` whose sha256 differs from the manifest's is refused, and
//! any other string is a parse error naming the key.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use decision_node::bundle::SENSING;
use decision_node::config::TauU;
use decision_node::log::read_log;
use decision_node::session::Session;
use decision_node::{Bundle, Engine, NodeConfig};

/// A copy of the tiny bundle, with `sensing.json` holding `tau_u` (listed in
/// the manifest) when given.
fn bundle_copy(dir: &Path, tau_u: Option<f64>) -> PathBuf {
    let b = dir.join("bundle");
    std::fs::create_dir_all(&b).unwrap();
    for e in std::fs::read_dir(common::fixture_dir()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), b.join(e.file_name())).unwrap();
    }
    if let Some(t) = tau_u {
        let rec = serde_json::json!({"format": "ob.sensing.v1", "tau_u": t, "quantile": 0.9, "fold": "cal", "k": 32});
        let bytes = serde_json::to_vec_pretty(&rec).unwrap();
        std::fs::write(b.join(SENSING), &bytes).unwrap();
        let mpath = b.join("manifest.json");
        let mut manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
        manifest["files"][SENSING] = outcome_head::bundle::sha256_hex(&bytes).into();
        std::fs::write(&mpath, serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
    }
    b
}

fn config(text: &str, log: &Path) -> NodeConfig {
    let mut cfg = NodeConfig::from_toml_str(text, Path::new("node.toml")).unwrap();
    cfg.decision.k = 4;
    cfg.node.log = log.to_path_buf();
    cfg
}

/// The `/ob/config` record of a session on `bundle` with `cfg`.
fn logged_config(bundle: &Bundle, cfg: NodeConfig) -> serde_json::Value {
    let path = cfg.node.log.clone();
    let mut s = Session::create(bundle, cfg).unwrap();
    s.finish().unwrap();
    read_log(&path).unwrap().messages[0].json.clone()
}

#[test]
fn a_number_is_used_as_given() {
    let dir = tempfile::tempdir().unwrap();
    // A bundle's recorded threshold does not override a number.
    let b = Bundle::load(bundle_copy(dir.path(), Some(0.5)), None).unwrap();
    let cfg = config("[decision]\ntau_u = 0.03\n", &dir.path().join("a.mcap"));
    assert_eq!(cfg.decision.tau_u, TauU::Value(0.03));
    assert_eq!(Engine::new(&b, cfg.clone()).unwrap().config().decision.tau_u, TauU::Value(0.03));
    let rec = logged_config(&b, cfg);
    assert_eq!(rec.pointer("/config/decision/tau_u").unwrap(), 0.03);
    assert_eq!(rec.pointer("/sensing/tau_u/source").unwrap(), "config");
    assert_eq!(rec.pointer("/sensing/tau_u/bundle_record/record/tau_u").unwrap(), 0.5);
    // An integer is a number too.
    let cfg = config("[decision]\ntau_u = 0\n", &dir.path().join("b.mcap"));
    assert_eq!(cfg.decision.tau_u, TauU::Value(0.0));
}

#[test]
fn bundle_takes_the_recorded_threshold_and_logs_the_number() {
    let dir = tempfile::tempdir().unwrap();
    let b = Bundle::load(bundle_copy(dir.path(), Some(0.0375)), None).unwrap();
    assert_eq!(b.sensing.as_ref().unwrap().tau_u, 0.0375);
    let cfg = config("[decision]\ntau_u = \"bundle\"\n", &dir.path().join("a.mcap"));
    assert_eq!(cfg.decision.tau_u, TauU::Bundle);
    let engine = Engine::new(&b, cfg.clone()).unwrap();
    assert_eq!(engine.config().decision.tau_u, TauU::Value(0.0375));
    let rec = logged_config(&b, cfg);
    // The logged config has the number, so replay rebuilds the same node.
    assert_eq!(rec.pointer("/config/decision/tau_u").unwrap(), 0.0375);
    assert_eq!(rec.pointer("/sensing/tau_u/value").unwrap(), 0.0375);
    assert_eq!(rec.pointer("/sensing/tau_u/source").unwrap(), "bundle");
    let logged: NodeConfig = serde_json::from_value(rec["config"].clone()).unwrap();
    assert_eq!(logged.decision.tau_u, TauU::Value(0.0375));
}

#[test]
fn bundle_without_the_file_is_refused_naming_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let bdir = bundle_copy(dir.path(), None);
    let b = Bundle::load(&bdir, None).unwrap();
    assert!(b.sensing.is_none());
    let cfg = config("[decision]\ntau_u = \"bundle\"\n", &dir.path().join("a.mcap"));
    let err = Engine::new(&b, cfg.clone()).unwrap_err().to_string();
    assert!(err.contains(SENSING) && err.contains("decision.tau_u"), "{err}");
    let err = Session::create(&b, cfg).unwrap_err().to_string();
    assert!(err.contains(SENSING) && err.contains("decision.tau_u"), "{err}");
    assert!(!dir.path().join("a.mcap").exists(), "refused before the log is created");

    // The binary refuses at start (exit 2), before serving.
    let toml = dir.path().join("node.toml");
    std::fs::write(&toml, "[decision]\ntau_u = \"bundle\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_decision-node"))
        .args(["run", "--bundle"])
        .arg(&bdir)
        .arg("--config")
        .arg(&toml)
        .arg("--prefix")
        .arg(format!("tau-u-{}", std::process::id()))
        .arg("--log")
        .arg(dir.path().join("run.mcap"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(SENSING) && stderr.contains("decision.tau_u"), "{stderr}");
    assert!(!String::from_utf8_lossy(&out.stdout).contains("ready"));
}

#[test]
fn a_tampered_record_and_other_strings_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bdir = bundle_copy(dir.path(), Some(0.01));
    std::fs::write(bdir.join(SENSING), "{\"tau_u\": 0.5}\n").unwrap();
    let err = Bundle::load(&bdir, None).unwrap_err().to_string();
    assert!(err.contains("files.sensing.json"), "{err}");
    let err = NodeConfig::from_toml_str("[decision]\ntau_u = \"bundl\"\n", Path::new("x.toml")).unwrap_err();
    let err = err.to_string();
    assert!(err.contains("x.toml") && err.contains("tau_u") && err.contains("bundle"), "{err}");
    let err = NodeConfig::from_toml_str("[decision]\ntau_u = -1.0\n", Path::new("x.toml")).unwrap_err().to_string();
    assert!(err.contains("decision.tau_u"), "{err}");
}
