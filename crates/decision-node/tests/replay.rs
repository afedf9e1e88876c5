//! Deterministic replay: same inputs give the same payloads, 1 and 2 threads
//! agree, the log replays bit for bit, and damaged logs give clear errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::process::Command;

use common::*;
use decision_node::log::{Channel, LogWriter, read_log};
use decision_node::msg::Verdict;
use decision_node::replay::{inspect, replay};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_decision-node"))
}

#[test]
fn same_inputs_twice_give_identical_payloads_and_threads_agree() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let a = run_script(&b, config(&dir.path().join("a.mcap"), 1));
    let again = run_script(&b, config(&dir.path().join("b.mcap"), 1));
    let two = run_script(&b, config(&dir.path().join("c.mcap"), 2));
    assert!(a.len() > 20, "{} messages", a.len());
    assert_eq!(bytes(&a), bytes(&again));
    assert_eq!(bytes(&a), bytes(&two), "1 and 2 scoring threads must agree bit for bit");
    // The script exercises every verdict but sense-or-not and both reject kinds.
    let count = |v: Verdict| a.iter().filter(|m| m.verdict == v as u32).count();
    assert!(count(Verdict::Act) > 0 && count(Verdict::Rejected) >= 4, "{a:?}");
    assert!(a.iter().any(|m| m.reject_code == 3) && a.iter().any(|m| m.reject_code == 1));
    assert!(a.iter().any(|m| m.reject_code == 101) && a.iter().any(|m| m.reject_code == 102));
}

/// The logged decision records (their bytes in the log, without the
/// run-varying `timing` object) of one decision split over 1, 2 and 3
/// threads are identical (issue 16: a fixed partition of the K x N_a pairs
/// and a fixed reduction order).
#[test]
fn logged_decision_records_are_identical_for_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let logged = |threads: usize| -> Vec<Vec<u8>> {
        let path = dir.path().join(format!("t{threads}.mcap"));
        run_script(&b, config(&path, threads));
        let mut out = Vec::new();
        decision_node::log::visit_log(&path, |_, topic, data| {
            if topic == "/ob/decision" {
                let text = std::str::from_utf8(data).unwrap();
                let cut = text.find(",\"timing\":").expect("a timing key");
                let end = cut + text[cut..].find('}').unwrap() + 1;
                out.push([&data[..cut], &data[end..]].concat());
            }
            Ok(())
        })
        .unwrap();
        out
    };
    let one = logged(1);
    assert!(one.len() > 20, "{} decisions", one.len());
    for threads in [2, 3] {
        let other = logged(threads);
        assert_eq!(one.len(), other.len());
        for (i, (a, b)) in one.iter().zip(&other).enumerate() {
            assert!(
                a == b,
                "decision {i} differs on {threads} threads:\n{}\n{}",
                String::from_utf8_lossy(a),
                String::from_utf8_lossy(b)
            );
        }
    }
}

#[test]
fn replay_is_bit_exact_on_one_and_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let path = dir.path().join("run.mcap");
    run_script(&b, config(&path, 2));
    let log = read_log(&path).unwrap();
    assert!(log.truncated.is_none(), "{:?}", log.truncated);
    for threads in [1, 2] {
        let report = replay(&log, &b, threads).unwrap();
        assert!(report.divergence.is_none(), "{}", report.divergence.unwrap());
        assert!(report.compared > 25, "compared {}", report.compared);
    }
    let out = bin().arg("replay").arg(&path).arg("--bundle").arg(fixture_dir()).output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("replay identical"));
    let summary = inspect(&log);
    assert_eq!(summary["complete"], true);
    assert!(summary["verdicts"]["rejected"].as_u64().unwrap() >= 2);
    assert!(summary["feedback_applied"].as_u64().unwrap() > 0);
    let out = bin().arg("inspect").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&out.stdout).contains("coverage"));
}

#[test]
fn a_suffix_replays_alone() {
    // Scoring depends on (seed, seq) only: a fresh engine scores any latent of
    // the log exactly as the logged run did.
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let path = dir.path().join("run.mcap");
    let cfg = config(&path, 1);
    run_script(&b, cfg.clone());
    let log = read_log(&path).unwrap();
    let engine = decision_node::Engine::new(&b, cfg).unwrap();
    let mut ws = decision_node::Workspace::default();
    let last = log.messages.iter().rev().find(|m| m.topic == "/ob/latent").unwrap();
    let rec: decision_node::record::LatentRecord = serde_json::from_value(last.json.clone()).unwrap();
    let scored = engine.score(&rec.to_msg(), &mut ws);
    let logged = log.messages[last.index + 1..].iter().find(|m| m.topic == "/ob/decision").unwrap();
    let s: Vec<f32> = logged.json["cand_s"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
    assert_eq!(scored.s, s);
}

#[test]
fn a_changed_output_is_reported_as_the_first_divergence() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let path = dir.path().join("run.mcap");
    run_script(&b, config(&path, 1));
    let log = read_log(&path).unwrap();
    // Rewrite the log with one decision's cand_s[0] nudged by one ulp.
    let tampered = dir.path().join("tampered.mcap");
    let mut w = LogWriter::create(&tampered, 64).unwrap();
    let mut done = false;
    let mut target_index = 0;
    for m in &log.messages {
        let mut json = m.json.clone();
        let ch = match m.topic.as_str() {
            "/ob/config" => Channel::Config,
            "/ob/latent" => Channel::Latent,
            "/ob/decision" => Channel::Decision,
            "/ob/feedback" => Channel::Feedback,
            "/ob/aci" => Channel::Aci,
            "/ob/probe" => Channel::Probe,
            _ => Channel::Reject,
        };
        if !done && m.topic == "/ob/decision" && json["cand_s"].as_array().is_some_and(|a| !a.is_empty()) {
            let x = json["cand_s"][0].as_f64().unwrap() as f32;
            json["cand_s"][0] = serde_json::Value::from(f32::from_bits(x.to_bits() + 1) as f64);
            done = true;
            target_index = m.index;
        }
        w.write(ch, &json).unwrap();
    }
    w.finish().unwrap();
    let report = replay(&read_log(&tampered).unwrap(), &b, 1).unwrap();
    let d = report.divergence.expect("the tampered log must diverge");
    assert_eq!(d.index, Some(target_index));
    assert!(d.fields.iter().any(|f| f.starts_with("cand_s")), "{d}");
    let out = bin().arg("replay").arg(&tampered).arg("--bundle").arg(fixture_dir()).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("first divergence") && stdout.contains("cand_s"), "{stdout}");
}

#[test]
fn truncated_or_corrupted_logs_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let path = dir.path().join("run.mcap");
    run_script(&b, config(&path, 1));
    let bytes = std::fs::read(&path).unwrap();

    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let log = read_log(&cut).unwrap();
    assert!(log.truncated.is_some() && !log.messages.is_empty());
    let out = bin().arg("replay").arg(&cut).arg("--bundle").arg(fixture_dir()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("truncated"));
    let out =
        bin().arg("replay").arg(&cut).arg("--bundle").arg(fixture_dir()).arg("--allow-truncated").output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));

    let mut bad = bytes.clone();
    let mid = bad.len() / 3;
    for x in &mut bad[mid..mid + 64] {
        *x ^= 0x5a;
    }
    let corrupt = dir.path().join("corrupt.mcap");
    std::fs::write(&corrupt, &bad).unwrap();
    let out = bin().arg("replay").arg(&corrupt).arg("--bundle").arg(fixture_dir()).output().unwrap();
    assert!(matches!(out.status.code(), Some(1 | 2)), "no panic: {:?}", out.status);
    let out = bin().arg("inspect").arg(&corrupt).output().unwrap();
    assert!(matches!(out.status.code(), Some(0 | 2)), "no panic: {:?}", out.status);

    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file at all").unwrap();
    let out = bin().arg("replay").arg(&junk).arg("--bundle").arg(fixture_dir()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("junk.mcap"));
    let out = bin().arg("inspect").arg(dir.path().join("missing.mcap")).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_logged_config_out_of_range_is_refused_naming_the_key() {
    // Replay rebuilds the engine from /ob/config; a corrupted config (here K = 0)
    // is a typed error naming the log and the key, not a run with a config the
    // node would have refused.
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let path = dir.path().join("run.mcap");
    run_script(&b, config(&path, 1));
    let log = read_log(&path).unwrap();
    let bad = dir.path().join("bad.mcap");
    let mut w = LogWriter::create(&bad, 64).unwrap();
    for m in &log.messages {
        let mut json = m.json.clone();
        if m.topic == "/ob/config" {
            json["config"]["decision"]["k"] = serde_json::json!(0);
        }
        w.write(Channel::from_topic(&m.topic).unwrap(), &json).unwrap();
    }
    w.finish().unwrap();
    let err = replay(&read_log(&bad).unwrap(), &b, 1).unwrap_err().to_string();
    assert!(err.contains("bad.mcap") && err.contains("decision.k"), "{err}");
    let out = bin().arg("replay").arg(&bad).arg("--bundle").arg(fixture_dir()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// Normals drawn ahead for the next seq (what the serving session does after
/// each decision) give the decision the bits of drawing them when its
/// message comes; normals drawn for another seq are not used, and either
/// way they are used at most once.
#[test]
fn normals_drawn_ahead_change_no_bit() {
    use decision_node::decide::{Engine, Workspace};
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let engine = Engine::new(&b, config(&dir.path().join("e.mcap"), 1)).unwrap();
    let d = b.head.latent_dim();
    for seq in [0, 1, 4, 7] {
        let m = latent_for(d, seq);
        let fresh = engine.score(&m, &mut Workspace::default());
        assert!(fresh.reject.is_none() && !fresh.s.is_empty(), "seq {seq}");
        for ahead in [seq as u64, seq as u64 + 1] {
            let mut ws = Workspace::default();
            engine.prepare(ahead, &mut ws);
            assert_eq!(ws.prepared(), Some(ahead));
            let got = engine.score(&m, &mut ws);
            assert_eq!(ws.prepared(), None, "used or dropped once");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got.s), bits(&fresh.s), "seq {seq}, drawn for {ahead}");
            assert_eq!(bits(&got.v), bits(&fresh.v), "seq {seq}, drawn for {ahead}");
            assert_eq!(got, fresh);
        }
    }
}
