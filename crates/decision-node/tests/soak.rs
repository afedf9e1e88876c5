//! A short soak (issue 18): `decision-node soak` drives a real `decision-node
//! run` child for 15 s with the full traffic mix; every latent must get its
//! decision (received and logged), nothing may be undelivered, every malformed
//! class must come back with its code, and the node must exit 0 on SIGTERM.
//! The 30-minute soak at 500 decisions/s is `make soak` (not part of `make
//! test`); its measurements are in docs/hardening.md.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

#[test]
fn a_short_soak_loses_nothing_and_every_malformed_input_gets_its_code() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("node.toml");
    // Small K and N_a keep the debug build's decisions cheap; a small decision
    // memory makes the growing scene ids evict decisions, scenes and probes.
    std::fs::write(&cfg, "[node]\ndecision_memory = 64\nflush_every = 16\n[decision]\nk = 2\nn_a = 2\n").unwrap();
    let log = dir.path().join("soak.mcap");
    let json = dir.path().join("soak.json");
    let out = Command::new(env!("CARGO_BIN_EXE_decision-node"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .args(["soak", "--seconds", "15", "--rate", "40", "--malformed", "0.1", "--probe", "0.5", "--sample-s", "1"])
        .arg("--config")
        .arg(&cfg)
        .arg("--log")
        .arg(&log)
        .arg("--json")
        .arg(&json)
        .arg("--keep-log")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let checks = &r["checks"];
    assert_eq!(checks["node_ran_and_exited_0"], true, "{stderr}");
    assert_eq!(checks["every_decision_logged"], true, "{}", r["log"]);
    assert_eq!(checks["nothing_undelivered"], true, "{} {}", r["totals"], r["log"]);
    let totals = &r["totals"];
    let sent = totals["latents_sent"].as_u64().unwrap();
    assert!(sent >= 15 * 40 * 9 / 10, "sent {sent} latents in 15 s at 40 Hz");
    assert_eq!(totals["decisions_received"].as_u64(), Some(sent));
    assert_eq!(r["log"]["decisions"].as_u64(), Some(sent));
    assert_eq!(r["log"]["latents"].as_u64(), Some(sent));
    // Every malformed latent came back with the code of its class.
    let expected = r["malformed_latents_by_expected_code"].as_object().unwrap();
    assert!(expected.len() >= 8, "every class was sent: {expected:?}");
    for (name, n) in expected {
        assert_eq!(&r["rejects_received"][name], n, "{name}: {}", r["rejects_received"]);
    }
    // The mix reached sensing and feedback, and the node's closing line agrees.
    assert!(totals["followup_latents"].as_u64().unwrap() > 0, "{totals}");
    assert!(totals["feedback_answers"].as_u64().unwrap() > 0, "{totals}");
    let closing = r["node"]["closing_line"].as_str().unwrap();
    assert!(closing.contains(&format!("received latents {sent} ")) && closing.contains("undelivered 0"), "{closing}");
    assert!(!r["samples"].as_array().unwrap().is_empty() && r["rss"]["max_after_kb"].as_u64().unwrap() > 0);
}
