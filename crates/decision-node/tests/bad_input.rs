//! Bad input (docs/messages.md, reject codes): every malformed LatentMsg and FeedbackMsg class gets
//! verdict 3 and its reject code, is logged and counted, and the node keeps
//! serving; a bad bundle or config is refused at start, naming file and field.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::process::Command;

use common::*;
use decision_node::bench::synthetic_latent;
use decision_node::log::read_log;
use decision_node::msg::{DecisionMsg, FeedbackMsg, LatentMsg, RejectCode, Verdict};
use decision_node::session::Session;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_decision-node"))
}

#[test]
fn every_malformed_class_is_rejected_logged_counted_and_the_node_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let d = b.head.latent_dim();
    let path = dir.path().join("bad.mcap");
    let mut session = Session::create(&b, config(&path, 1)).unwrap();
    let mut out: Vec<DecisionMsg> = Vec::new();
    let good = |seq: u64| with_candidates(synthetic_latent(d, seq), 6);
    let mut latent_cases: Vec<(LatentMsg, RejectCode)> = Vec::new();
    let mut m = good(100);
    m.latent_dim = 32;
    latent_cases.push((m, RejectCode::LatentDim));
    let mut m = good(101);
    m.latent_dim = 1000;
    latent_cases.push((m, RejectCode::LatentDim));
    let mut m = good(102);
    m.n_cand = 33;
    latent_cases.push((m, RejectCode::NCand));
    let mut m = good(103);
    m.mu[0] = f32::INFINITY;
    latent_cases.push((m, RejectCode::NonFiniteLatent));
    let mut m = good(104);
    m.logvar[63] = f32::NAN;
    latent_cases.push((m, RejectCode::NonFiniteLatent));
    let mut m = good(105);
    m.logvar[10] = 50.0;
    latent_cases.push((m, RejectCode::LogvarBand));
    let mut m = good(106);
    m.cand[2][4] = f32::NAN;
    latent_cases.push((m, RejectCode::NonFiniteCandidate));
    let mut m = good(107);
    m.cand[0][6] = -0.01; // negative opening
    latent_cases.push((m, RejectCode::CandidateOutOfSpace));
    let mut m = good(108);
    m.cand[1][3] = 4.0; // rotation angle > pi
    latent_cases.push((m, RejectCode::CandidateOutOfSpace));
    let mut m = good(109);
    m.cand[5][0] = 7.0; // outside the workspace
    latent_cases.push((m, RejectCode::CandidateOutOfSpace));
    let mut m = good(110);
    m.cand[3][6] = 0.5; // wider than the gripper opens
    latent_cases.push((m, RejectCode::CandidateOutOfSpace));

    for (i, (m, _)) in latent_cases.iter().enumerate() {
        out.extend(feed_latent(&mut session, m));
        // The node keeps serving: a good latent right after is decided.
        out.extend(feed_latent(&mut session, &good(200 + i as u64)));
    }
    // A decision that acted, for the feedback cases: look for one.
    let mut acted = None;
    for seq in 300..400 {
        let dm = feed_latent(&mut session, &synthetic_latent(d, seq))[0];
        out.push(dm);
        if dm.verdict == Verdict::Act as u32 {
            acted = Some(dm);
            break;
        }
    }
    let acted = acted.expect("the fixture acts on some latent");
    let not_acted =
        out.iter().find(|m| m.verdict == Verdict::Abstain as u32 || m.verdict == Verdict::Sense as u32).copied();
    let fb =
        |seq: u64, scene: u64| FeedbackMsg { decision_seq: seq, scene_id: scene, success: 1, ..Default::default() };
    let mut feedback_cases = vec![
        (fb(123_456, 0), RejectCode::FeedbackUnknownDecision),
        (FeedbackMsg { success: 2, ..fb(acted.seq, acted.scene_id) }, RejectCode::FeedbackBadSuccess),
        (FeedbackMsg { margin: f32::NAN, ..fb(acted.seq, acted.scene_id) }, RejectCode::FeedbackNonFinite),
        (FeedbackMsg { slip: f32::INFINITY, ..fb(acted.seq, acted.scene_id) }, RejectCode::FeedbackNonFinite),
        (FeedbackMsg { slip: -1.0, ..fb(acted.seq, acted.scene_id) }, RejectCode::FeedbackNegativeSlip),
        (fb(acted.seq, acted.scene_id + 1), RejectCode::FeedbackSceneMismatch),
    ];
    if let Some(n) = not_acted {
        feedback_cases.push((fb(n.seq, n.scene_id), RejectCode::FeedbackNotActed));
    }
    let n_before = out.len();
    for (f, _) in &feedback_cases {
        out.extend(feed_feedback(&mut session, f));
    }
    // Good feedback applies (nothing published); a second copy is a duplicate.
    assert!(feed_feedback(&mut session, &fb(acted.seq, acted.scene_id)).is_empty());
    out.extend(feed_feedback(&mut session, &fb(acted.seq, acted.scene_id)));
    feedback_cases.push((fb(acted.seq, acted.scene_id), RejectCode::FeedbackDuplicate));
    session.finish().unwrap();

    // Latent answers: reject, good, reject, good, ...
    for (i, (_, code)) in latent_cases.iter().enumerate() {
        let r = out[2 * i];
        assert_eq!((r.verdict, r.reject_code), (3, *code as u32), "case {i}: {r:?}");
        assert_ne!(out[2 * i + 1].verdict, 3, "case {i}: the next good latent is decided");
    }
    let fb_answers: Vec<u32> = out[n_before..].iter().map(|m| m.reject_code).collect();
    let expected: Vec<u32> = feedback_cases.iter().map(|(_, c)| *c as u32).collect();
    assert_eq!(fb_answers, expected);
    assert!(out[n_before..].iter().all(|m| m.verdict == 3));

    let counts = session.engine.counts();
    assert_eq!(counts.rejects_total as usize, latent_cases.len() + feedback_cases.len());
    assert_eq!(counts.feedback, 1);
    // Logged: one /ob/reject per case, with running counts and a detail.
    let log = read_log(&path).unwrap();
    let rejects: Vec<_> = log.messages.iter().filter(|m| m.topic == "/ob/reject").collect();
    assert_eq!(rejects.len(), latent_cases.len() + feedback_cases.len());
    assert_eq!(rejects.last().unwrap().json["count_total"], rejects.len() as u64);
    assert!(rejects.iter().all(|r| !r.json["detail"].as_str().unwrap().is_empty()));
    // And the log with its rejects replays bit for bit.
    let report = decision_node::replay::replay(&log, &b, 1).unwrap();
    assert!(report.divergence.is_none(), "{}", report.divergence.unwrap());
}

fn feed_latent(session: &mut Session, m: &LatentMsg) -> Vec<DecisionMsg> {
    let mut got = Vec::new();
    session
        .latents(&[(*m, 0)], &mut |d| {
            got.push(d);
            Ok(())
        })
        .unwrap();
    got
}

fn feed_feedback(session: &mut Session, f: &FeedbackMsg) -> Vec<DecisionMsg> {
    let mut got = Vec::new();
    session
        .feedback(f, 0, &mut |d| {
            got.push(d);
            Ok(())
        })
        .unwrap();
    got
}

fn copy_fixture(dst: &std::path::Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(fixture_dir()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
    }
}

fn run_refused(args: &[&std::ffi::OsStr]) -> String {
    let out = bin().arg("run").args(args).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "must refuse at start: {}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_bad_bundle_or_config_is_refused_at_start_naming_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("x.mcap");
    let cfg_ok = dir.path().join("ok.toml");
    std::fs::write(&cfg_ok, format!("[node]\nprefix = \"refused\"\nlog = {:?}\n", log.display().to_string())).unwrap();

    // A head file changed after export: the hash check names head.json.
    let b1 = dir.path().join("b1");
    copy_fixture(&b1);
    let text =
        std::fs::read_to_string(b1.join("head.json")).unwrap().replace("\"latent_dim\": 64", "\"latent_dim\": 32");
    std::fs::write(b1.join("head.json"), text).unwrap();
    let err = run_refused(&["--bundle".as_ref(), b1.as_os_str(), "--config".as_ref(), cfg_ok.as_os_str()]);
    assert!(err.contains("head.json"), "{err}");

    // A calibration that contradicts the manifest.
    let b2 = dir.path().join("b2");
    copy_fixture(&b2);
    let text =
        std::fs::read_to_string(b2.join("calibration.json")).unwrap().replace("\"alpha\": 0.1", "\"alpha\": 0.2");
    std::fs::write(b2.join("calibration.json"), text).unwrap();
    let err = run_refused(&["--bundle".as_ref(), b2.as_os_str(), "--config".as_ref(), cfg_ok.as_os_str()]);
    assert!(err.contains("manifest.json") && err.contains("calibration.json"), "{err}");

    // An invalid calibration field (via --calibration, which skips the manifest).
    let bad_cal = dir.path().join("cal.json");
    std::fs::write(&bad_cal, r#"{"alpha": 0.1, "protocol": "nope", "n": 1, "scores": [0.1]}"#).unwrap();
    let err = run_refused(&[
        "--bundle".as_ref(),
        fixture_dir().as_os_str(),
        "--calibration".as_ref(),
        bad_cal.as_os_str(),
        "--config".as_ref(),
        cfg_ok.as_os_str(),
    ]);
    assert!(err.contains("cal.json") && err.contains("protocol"), "{err}");

    // A missing bundle.
    let err = run_refused(&["--bundle".as_ref(), dir.path().join("nope").as_os_str()]);
    assert!(err.contains("nope"), "{err}");

    // Config: a value out of range, an unknown key, a wrong type.
    for (text, field) in [
        ("[decision]\nk = 0\n", "decision.k"),
        ("[node]\nflush_every = 100\n", "node.flush_every"),
        ("[rho]\nwidth_max_m = 0.5\n", "rho.width_max_m"),
        ("[decision]\ntau = 1.0\n", "tau"),
        ("[aci]\ngamma = \"fast\"\n", "gamma"),
    ] {
        let cfg = dir.path().join("bad.toml");
        std::fs::write(&cfg, text).unwrap();
        let err = run_refused(&["--bundle".as_ref(), fixture_dir().as_os_str(), "--config".as_ref(), cfg.as_os_str()]);
        assert!(err.contains("bad.toml") && err.contains(field), "{text}: {err}");
    }
    assert!(!log.exists(), "nothing is served or logged after a refusal");
}
