//! Sensing and probe assimilation in the node (docs/sensing.md): the sense
//! verdict names argmax_b alpha_omega, the budget is per scene, rejects 8, 9
//! and 108 keep the node serving, a PROBE feedback persists the Rust tta
//! posterior for the scene's next decision, and replay reproduces it all bit
//! for bit on one and two threads.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;
use std::process::Command;

use common::*;
use decision_node::log::{Channel, LogWriter, read_log};
use decision_node::msg::{
    DecisionMsg, FEEDBACK_FLAG_PROBE, FeedbackMsg, LATENT_FLAG_REENCODED, LATENT_FLAG_SENSE_RESPONSE, LatentMsg,
    RejectCode, Verdict,
};
use decision_node::record::{DecisionRecord, ProbeRecord, f32s};
use decision_node::replay::replay;
use decision_node::session::Session;
use decision_node::{Bundle, Engine, FeedbackOutcome, NodeConfig, Workspace};
use outcome_head::{Gaussian, Outcome};

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn message_latent(m: &LatentMsg, d: usize) -> Gaussian {
    Gaussian { mu: m.mu[..d].to_vec(), logvar: m.logvar[..d].to_vec() }
}

/// A latent of `scene`, its N_a candidates drawn by the node from rho.
fn scene_latent(d: usize, seq: u64, scene: u64) -> LatentMsg {
    let mut m = decision_node::bench::synthetic_latent(d, seq);
    m.scene_id = scene;
    m
}

fn probe_feedback(d: &DecisionMsg, success: u8) -> FeedbackMsg {
    FeedbackMsg {
        decision_seq: d.seq,
        scene_id: d.scene_id,
        success,
        margin: 0.012,
        slip: 0.0,
        flags: FEEDBACK_FLAG_PROBE,
        ..Default::default()
    }
}

fn no_sense_config(log: &Path) -> NodeConfig {
    let mut cfg = config(log, 1);
    cfg.decision.tau_u = decision_node::config::TauU::Value(1e9);
    cfg
}

#[test]
fn sense_verdict_names_the_argmax_viewpoint() {
    let b = bundle();
    let acq = b.acquisition.clone().expect("bundle-tiny has acquisition files");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("x.mcap"), 1);
    cfg.decision.tau_u = decision_node::config::TauU::Value(0.0);
    let mut engine = Engine::new(&b, cfg).unwrap();
    assert!(engine.sensing_enabled());
    let d = b.head.latent_dim();
    let mut ws = Workspace::default();
    let mut chosen = std::collections::BTreeSet::new();
    for seq in 0..40_u64 {
        let m = scene_latent(d, seq, 1000 + seq);
        let out = engine.on_latent(&m, &mut ws);
        assert_eq!(out.msg.verdict, Verdict::Sense as u32, "seq {seq}: U > 0 with budget left");
        let scores = acq.scores(&m.mu[..d], &m.logvar[..d]).unwrap();
        let best = (0..scores.len()).find(|&i| scores.iter().all(|&x| x <= scores[i])).unwrap();
        assert_eq!(out.msg.viewpoint, best as i32, "seq {seq}: {scores:?}");
        assert_eq!(bits(&f32s(&out.record.alpha)), bits(&scores));
        assert_eq!(out.record.latent_used.as_ref().unwrap().source, "message");
        assert_eq!(engine.outstanding_sense(m.scene_id), Some(seq));
        chosen.insert(best);
    }
    assert!(chosen.len() >= 2, "the fixture's choice depends on the latent: {chosen:?}");
}

#[test]
fn sense_budget_is_per_scene_and_answers_need_an_outstanding_verdict() {
    let b = bundle();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("x.mcap"), 1);
    cfg.decision.tau_u = decision_node::config::TauU::Value(0.0);
    cfg.decision.sense_budget = 1;
    let mut engine = Engine::new(&b, cfg).unwrap();
    let d = b.head.latent_dim();
    let mut ws = Workspace::default();
    let first = engine.on_latent(&scene_latent(d, 1, 5), &mut ws);
    assert_eq!(first.msg.verdict, Verdict::Sense as u32);
    assert_eq!(first.record.sense_budget_left, 0);
    // Same scene, budget spent: no second sense verdict.
    let again = engine.on_latent(&scene_latent(d, 2, 5), &mut ws);
    assert_ne!(again.msg.verdict, Verdict::Sense as u32);
    // Another scene has its own budget.
    assert_eq!(engine.on_latent(&scene_latent(d, 3, 6), &mut ws).msg.verdict, Verdict::Sense as u32);
    // The answer to scene 5's sense verdict is accepted once.
    let mut resp = scene_latent(d, 4, 5);
    resp.flags = LATENT_FLAG_SENSE_RESPONSE;
    resp.view_count = 2;
    let answered = engine.on_latent(&resp, &mut ws);
    assert_ne!(answered.msg.verdict, Verdict::Rejected as u32);
    assert_eq!(answered.record.sense_response_to, Some(1));
    assert_eq!(engine.outstanding_sense(5), None);
    let mut twice = resp;
    twice.seq = 5;
    let out = engine.on_latent(&twice, &mut ws);
    assert_eq!(
        (out.msg.verdict, out.msg.reject_code),
        (Verdict::Rejected as u32, RejectCode::SenseUnknownScene as u32)
    );
    assert!(out.reject.unwrap().detail.contains("scene 5"));
}

/// bundle-tiny without its acquisition files (manifest entries removed).
fn bundle_without_acquisition(dst: &Path) -> Bundle {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(fixture_dir()).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().into_string().unwrap();
        if !name.starts_with("acquisition.") {
            std::fs::copy(e.path(), dst.join(&name)).unwrap();
        }
    }
    let mpath = dst.join("manifest.json");
    let mut manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
    let files = manifest["files"].as_object_mut().unwrap();
    files.remove("acquisition.json");
    files.remove("acquisition.safetensors");
    std::fs::write(&mpath, serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
    Bundle::load(dst, None).unwrap()
}

#[test]
fn sensing_is_disabled_without_acquisition_files_and_a_mismatch_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle_without_acquisition(&dir.path().join("plain"));
    assert!(b.acquisition.is_none());
    let log = dir.path().join("plain.mcap");
    let mut cfg = config(&log, 1);
    cfg.decision.tau_u = decision_node::config::TauU::Value(0.0);
    let mut session = Session::create(&b, cfg).unwrap();
    assert!(!session.engine.sensing_enabled());
    let d = b.head.latent_dim();
    let mut published = Vec::new();
    let batch: Vec<_> = (0..20).map(|s| (scene_latent(d, s, s), 0)).collect();
    session
        .latents(&batch, &mut |m| {
            published.push(m);
            Ok(())
        })
        .unwrap();
    session.finish().unwrap();
    assert!(published.iter().all(|m| m.verdict != Verdict::Sense as u32 && m.viewpoint == -1));
    let contents = read_log(&log).unwrap();
    let config = &contents.messages[0].json;
    assert_eq!(config["sensing"]["enabled"], false);
    assert!(config["sensing"]["acquisition"].is_null());
    assert!(replay(&contents, &b, 1).unwrap().divergence.is_none());

    // With the files: enabled in /ob/config; a different n_viewpoints is refused.
    let full = bundle();
    let record = decision_node::record::config_record(&full, &NodeConfig::default(), "config");
    assert_eq!(record["sensing"]["enabled"], true);
    assert_eq!(record["sensing"]["n_viewpoints"], 8);
    let mut cfg = NodeConfig::default();
    cfg.decision.n_viewpoints = 6;
    let err = Engine::new(&full, cfg).unwrap_err().to_string();
    assert!(err.contains("acquisition.json") && err.contains("n_viewpoints") && err.contains('6'), "{err}");

    // One acquisition file without the other: the bundle is refused, naming it.
    let half = dir.path().join("half");
    bundle_without_acquisition(&half);
    std::fs::copy(fixture_dir().join("acquisition.json"), half.join("acquisition.json")).unwrap();
    let err = Bundle::load(&half, None).unwrap_err().to_string();
    assert!(err.contains("acquisition"), "{err}");
}

#[test]
fn rejects_8_9_108_are_logged_and_keep_the_node_serving() {
    let b = bundle();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("rejects.mcap");
    let mut cfg = config(&log, 1);
    cfg.decision.tau_u = decision_node::config::TauU::Value(1e9);
    let mut session = Session::create(&b, cfg).unwrap();
    let d = b.head.latent_dim();
    let mut published: Vec<DecisionMsg> = Vec::new();
    let mut sink = |m: DecisionMsg| -> decision_node::Result<()> {
        published.push(m);
        Ok(())
    };
    let mut zero = scene_latent(d, 1, 1);
    zero.view_count = 0;
    let mut nine = scene_latent(d, 2, 1);
    nine.view_count = 9;
    let mut unknown = scene_latent(d, 3, 77);
    unknown.flags = LATENT_FLAG_SENSE_RESPONSE;
    let good = scene_latent(d, 4, 1);
    session.latents(&[(zero, 0), (nine, 0), (unknown, 0), (good, 0)], &mut sink).unwrap();
    // PROBE feedback for an unknown decision and for a rejected one; plain
    // feedback for an unknown decision keeps code 101.
    let probe_unknown =
        FeedbackMsg { decision_seq: 999, scene_id: 1, success: 1, flags: FEEDBACK_FLAG_PROBE, ..Default::default() };
    let probe_rejected =
        FeedbackMsg { decision_seq: 1, scene_id: 1, success: 1, flags: FEEDBACK_FLAG_PROBE, ..Default::default() };
    let plain_unknown = FeedbackMsg { decision_seq: 999, scene_id: 1, success: 1, ..Default::default() };
    for f in [probe_unknown, probe_rejected, plain_unknown] {
        session.feedback(&f, 0, &mut sink).unwrap();
    }
    session.latents(&[(scene_latent(d, 5, 2), 0)], &mut sink).unwrap();
    session.finish().unwrap();
    let codes: Vec<u32> = published.iter().map(|m| m.reject_code).collect();
    assert_eq!(codes[..3], [9, 9, 8]);
    assert_ne!(published[3].verdict, Verdict::Rejected as u32);
    assert_eq!(codes[4..7], [108, 108, 101]);
    assert_ne!(published[7].verdict, Verdict::Rejected as u32, "the node keeps serving");
    let contents = read_log(&log).unwrap();
    let rejects: Vec<(String, u64, String)> = contents
        .messages
        .iter()
        .filter(|m| m.topic == "/ob/reject")
        .map(|m| {
            (
                m.json["name"].as_str().unwrap().into(),
                m.json["code"].as_u64().unwrap(),
                m.json["detail"].as_str().unwrap().into(),
            )
        })
        .collect();
    let names: Vec<&str> = rejects.iter().map(|r| r.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "viewpoint_out_of_range",
            "viewpoint_out_of_range",
            "sense_unknown_scene",
            "probe_without_decision",
            "probe_without_decision",
            "feedback_unknown_decision"
        ]
    );
    assert!(rejects[0].2.contains("view_count = 0") && rejects[1].2.contains("1..=8"), "{rejects:?}");
    assert!(rejects[4].2.contains("rejected"), "{rejects:?}");
    assert!(replay(&contents, &b, 1).unwrap().divergence.is_none());
}

/// Runs latents of `scene` (with `flags`) one at a time until one is acted on.
fn act_on_scene(
    engine: &mut Engine,
    ws: &mut Workspace,
    d: usize,
    scene: u64,
    flags: u32,
    seqs: std::ops::Range<u64>,
) -> (LatentMsg, DecisionMsg) {
    let mut verdicts = [0; 4];
    for seq in seqs {
        let mut m = scene_latent(d, seq, scene);
        m.flags = flags;
        let out = engine.on_latent(&m, ws);
        verdicts[out.msg.verdict as usize] += 1;
        if out.msg.verdict == Verdict::Act as u32 {
            return (m, out.msg);
        }
    }
    panic!("no act verdict for scene {scene}: {verdicts:?}");
}

#[test]
fn probe_feedback_persists_the_rust_tta_posterior_for_the_next_decision() {
    let b = bundle();
    let dir = tempfile::tempdir().unwrap();
    let cfg = no_sense_config(&dir.path().join("x.mcap"));
    let tta = cfg.probe.tta();
    let seed = cfg.node.seed;
    let k = cfg.decision.k;
    let mut engine = Engine::new(&b, cfg).unwrap();
    let d = b.head.latent_dim();
    let mut ws = Workspace::default();
    let scene = 42;
    let (m, decision) = act_on_scene(&mut engine, &mut ws, d, scene, 0, 0..200);
    let action = decision.action;
    let outcome = Outcome { success: false, margin: 0.012, slip: 0.0 };

    let FeedbackOutcome::Applied(aci, Some(rec)) = engine.on_feedback(&probe_feedback(&decision, 0)) else {
        panic!("a valid PROBE feedback is applied and assimilated");
    };
    assert_eq!(aci.decision_seq, decision.seq);
    let want = b.head.assimilate_probe(&message_latent(&m, d), &action, outcome, &tta, seed, decision.seq).unwrap();
    assert_eq!((rec.kind.as_str(), rec.probes.clone()), ("probe", vec![decision.seq]));
    assert_eq!(bits(&f32s(&rec.mu)), bits(&want.posterior.mu));
    assert_eq!(bits(&f32s(&rec.logvar)), bits(&want.posterior.logvar));
    assert_eq!(bits(&f32s(&rec.prior_mu)), bits(&m.mu[..d]));
    assert!(rec.error.is_none() && rec.losses.len() == tta.steps);
    assert!(want.posterior.mu != m.mu[..d].to_vec(), "the probe moves the latent");
    assert_eq!(engine.persisted_latent(scene), Some(&want.posterior));

    // The next unflagged latent of the scene is decided on the persisted latent.
    let next = scene_latent(d, 500, scene);
    let out = engine.on_latent(&next, &mut ws);
    let used = out.record.latent_used.as_ref().unwrap();
    assert_eq!((used.source.as_str(), used.probes), ("persisted", 1));
    assert_eq!(bits(&f32s(&used.mu)), bits(&want.posterior.mu));
    let mut cand = Vec::new();
    decision_node::rng::sample_candidates(
        &engine.config().rho,
        seed,
        next.seq,
        engine.config().decision.n_a,
        &mut cand,
    );
    assert_eq!(bits(&f32s(&out.record.cand)), bits(&cand));
    let mix = b.head.mixture(&want.posterior.mu, &want.posterior.logvar, &cand, k, seed, next.seq).unwrap();
    assert_eq!(bits(&f32s(&out.record.cand_s)), bits(&mix.s));
    // Another scene is untouched.
    let other = engine.on_latent(&scene_latent(d, 501, scene + 1), &mut ws);
    assert_eq!(other.record.latent_used.unwrap().source, "message");

    // A re-encoded prior: the stored probe is assimilated again from it.
    let mut fresh = scene_latent(d, 502, scene);
    fresh.flags = LATENT_FLAG_REENCODED;
    let out = engine.on_latent(&fresh, &mut ws);
    let re = b.head.assimilate_probe(&message_latent(&fresh, d), &action, outcome, &tta, seed, decision.seq).unwrap();
    let probe = out.probe.expect("re-assimilation is logged");
    assert_eq!((probe.kind.as_str(), probe.seq, probe.probes.clone()), ("reassimilated", 502, vec![decision.seq]));
    assert_eq!(bits(&f32s(&probe.mu)), bits(&re.posterior.mu));
    let used = out.record.latent_used.unwrap();
    assert_eq!((used.source.as_str(), used.probes), ("reassimilated", 1));
    assert_eq!(bits(&f32s(&used.logvar)), bits(&re.posterior.logvar));
    assert_eq!(engine.persisted_latent(scene), Some(&re.posterior));

    // A second probe chains from the latent its decision used (a new prior
    // with the first probe re-assimilated).
    let (m2, second) = act_on_scene(&mut engine, &mut ws, d, scene, LATENT_FLAG_REENCODED, 600..800);
    let used2 = b.head.assimilate_probe(&message_latent(&m2, d), &action, outcome, &tta, seed, decision.seq).unwrap();
    let FeedbackOutcome::Applied(_, Some(rec2)) = engine.on_feedback(&probe_feedback(&second, 1)) else { panic!() };
    let success = Outcome { success: true, ..outcome };
    let chained = b.head.assimilate_probe(&used2.posterior, &second.action, success, &tta, seed, second.seq).unwrap();
    assert_eq!(bits(&f32s(&rec2.prior_mu)), bits(&used2.posterior.mu));
    assert_eq!(bits(&f32s(&rec2.mu)), bits(&chained.posterior.mu));
    // A third re-encoded prior re-assimilates both probes in order.
    let mut third = scene_latent(d, 900, scene);
    third.flags = LATENT_FLAG_REENCODED;
    let out = engine.on_latent(&third, &mut ws);
    let p = out.probe.unwrap();
    assert_eq!(p.probes, vec![decision.seq, second.seq]);
    let q1 = b.head.assimilate_probe(&message_latent(&third, d), &action, outcome, &tta, seed, decision.seq).unwrap();
    let q2 = b.head.assimilate_probe(&q1.posterior, &second.action, success, &tta, seed, second.seq).unwrap();
    assert_eq!(bits(&f32s(&p.mu)), bits(&q2.posterior.mu));
    assert_eq!(out.record.latent_used.unwrap().probes, 2);

    // Probe assimilation disabled: PROBE feedback drives ACI only.
    let mut cfg = no_sense_config(&dir.path().join("y.mcap"));
    cfg.probe.enabled = false;
    let mut off = Engine::new(&b, cfg).unwrap();
    let (_, dec) = act_on_scene(&mut off, &mut ws, d, scene, 0, 0..200);
    assert!(matches!(off.on_feedback(&probe_feedback(&dec, 0)), FeedbackOutcome::Applied(_, None)));
    assert!(off.persisted_latent(scene).is_none());
}

/// A script with sensing, sense responses, probes, re-encoded priors and
/// rejects, through a session on `threads` threads; returns what it published.
fn run_sensing_script(b: &Bundle, log: &Path, threads: usize) -> Vec<DecisionMsg> {
    let mut cfg = config(log, threads);
    cfg.decision.tau_u = decision_node::config::TauU::Value(0.0);
    cfg.decision.sense_budget = 1;
    let d = b.head.latent_dim();
    let mut session = Session::create(b, cfg).unwrap();
    let mut published: Vec<DecisionMsg> = Vec::new();
    let mut seq = 0_u64;
    for round in 0..4_u64 {
        // A burst: a new latent for each of 6 scenes (the first ones of a
        // scene get sense verdicts, later ones use persisted latents).
        let batch: Vec<_> = (0..6)
            .map(|s| {
                seq += 1;
                let mut m = scene_latent(d, seq, s);
                if round >= 2 && s % 2 == round % 2 {
                    m.flags = LATENT_FLAG_REENCODED;
                }
                (m, 0)
            })
            .collect();
        let before = published.len();
        session
            .latents(&batch, &mut |m| {
                published.push(m);
                Ok(())
            })
            .unwrap();
        // Answer the sense verdicts in one burst, then probe every act.
        let answers: Vec<_> = published[before..]
            .iter()
            .filter(|m| m.verdict == Verdict::Sense as u32)
            .map(|m| {
                seq += 1;
                let mut r = scene_latent(d, seq, m.scene_id);
                r.flags = LATENT_FLAG_SENSE_RESPONSE;
                r.view_count = 2;
                (r, 0)
            })
            .collect();
        session
            .latents(&answers, &mut |m| {
                published.push(m);
                Ok(())
            })
            .unwrap();
        let acts: Vec<DecisionMsg> =
            published[before..].iter().filter(|m| m.verdict == Verdict::Act as u32).copied().collect();
        for a in acts {
            let f = probe_feedback(&a, u8::from(a.seq % 3 != 0));
            session
                .feedback(&f, 0, &mut |m| {
                    published.push(m);
                    Ok(())
                })
                .unwrap();
        }
    }
    // Bad inputs in the middle of a session.
    let mut bad = scene_latent(d, 900, 3);
    bad.view_count = 0;
    let mut stray = scene_latent(d, 901, 3);
    stray.flags = LATENT_FLAG_SENSE_RESPONSE;
    session
        .latents(&[(bad, 0), (stray, 0), (scene_latent(d, 902, 3), 0)], &mut |m| {
            published.push(m);
            Ok(())
        })
        .unwrap();
    let f =
        FeedbackMsg { decision_seq: 900, scene_id: 3, success: 1, flags: FEEDBACK_FLAG_PROBE, ..Default::default() };
    session
        .feedback(&f, 0, &mut |m| {
            published.push(m);
            Ok(())
        })
        .unwrap();
    session.finish().unwrap();
    published
}

#[test]
fn replay_is_bit_exact_with_probes_and_sensing_on_one_and_two_threads() {
    let b = bundle();
    let dir = tempfile::tempdir().unwrap();
    let one = run_sensing_script(&b, &dir.path().join("one.mcap"), 1);
    let two = run_sensing_script(&b, &dir.path().join("two.mcap"), 2);
    assert_eq!(bytes(&one), bytes(&two), "1 and 2 scoring threads must agree bit for bit");
    let log = read_log(dir.path().join("two.mcap")).unwrap();
    let count = |t: &str| log.messages.iter().filter(|m| m.topic == t).count();
    assert!(count("/ob/probe") >= 3, "probe records: {}", count("/ob/probe"));
    let decisions: Vec<DecisionRecord> = log
        .messages
        .iter()
        .filter(|m| m.topic == "/ob/decision")
        .map(|m| serde_json::from_value(m.json.clone()).unwrap())
        .collect();
    let sources: std::collections::BTreeSet<String> =
        decisions.iter().filter_map(|r| r.latent_used.as_ref().map(|u| u.source.clone())).collect();
    assert!(sources.contains("persisted") && sources.contains("message"), "{sources:?}");
    assert!(decisions.iter().any(|r| r.verdict == Verdict::Sense as u32 && r.alpha.len() == 8));
    assert!(decisions.iter().any(|r| r.sense_response_to.is_some()));
    let probes: Vec<ProbeRecord> = log
        .messages
        .iter()
        .filter(|m| m.topic == "/ob/probe")
        .map(|m| serde_json::from_value(m.json.clone()).unwrap())
        .collect();
    assert!(probes.iter().any(|p| p.kind == "reassimilated"), "the re-encoded prior re-assimilates");
    assert!(one.iter().any(|m| m.reject_code == 9) && one.iter().any(|m| m.reject_code == 8));
    assert!(one.iter().any(|m| m.reject_code == 108));

    for threads in [1, 2] {
        let report = replay(&log, &b, threads).unwrap();
        assert!(report.divergence.is_none(), "{}", report.divergence.unwrap());
    }
    let summary = decision_node::replay::inspect(&log);
    assert_eq!(summary["sensing_enabled"], true);
    assert_eq!(
        summary["probe_updates"].as_u64().unwrap() + summary["reassimilations"].as_u64().unwrap(),
        count("/ob/probe") as u64
    );
    assert!(summary["decisions_on_persisted_latents"].as_u64().unwrap() > 0);
    let out = Command::new(env!("CARGO_BIN_EXE_decision-node"))
        .arg("replay")
        .arg(dir.path().join("two.mcap"))
        .arg("--bundle")
        .arg(fixture_dir())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));

    // One ulp in one persisted latent is a divergence on /ob/probe.
    let tampered = dir.path().join("tampered.mcap");
    let mut w = LogWriter::create(&tampered, 64).unwrap();
    let mut target = None;
    for m in &log.messages {
        let mut json = m.json.clone();
        if target.is_none() && m.topic == "/ob/probe" {
            let x = json["mu"][0].as_f64().unwrap() as f32;
            json["mu"][0] = serde_json::Value::from(f32::from_bits(x.to_bits() + 1) as f64);
            target = Some(m.index);
        }
        w.write(channel(&m.topic), &json).unwrap();
    }
    w.finish().unwrap();
    let d = replay(&read_log(&tampered).unwrap(), &b, 1).unwrap().divergence.expect("must diverge");
    assert_eq!((d.index, d.topic.as_str()), (target, "/ob/probe"));
    assert!(d.fields.iter().any(|f| f.starts_with("mu:")), "{d}");
}

fn channel(topic: &str) -> Channel {
    match topic {
        "/ob/config" => Channel::Config,
        "/ob/latent" => Channel::Latent,
        "/ob/decision" => Channel::Decision,
        "/ob/feedback" => Channel::Feedback,
        "/ob/aci" => Channel::Aci,
        "/ob/probe" => Channel::Probe,
        "/ob/reject" => Channel::Reject,
        other => panic!("unknown channel {other}"),
    }
}

#[test]
fn scene_state_and_stored_probes_are_bounded_by_decision_memory() {
    let b = bundle();
    let dir = tempfile::tempdir().unwrap();
    let d = b.head.latent_dim();
    let mut ws = Workspace::default();
    // Sense state: the oldest of more than decision_memory scenes is forgotten.
    let mut cfg = config(&dir.path().join("x.mcap"), 1);
    cfg.decision.tau_u = decision_node::config::TauU::Value(0.0);
    cfg.node.decision_memory = 3;
    let mut engine = Engine::new(&b, cfg).unwrap();
    for scene in 0..5_u64 {
        assert_eq!(engine.on_latent(&scene_latent(d, scene, scene), &mut ws).msg.verdict, Verdict::Sense as u32);
    }
    assert_eq!(engine.outstanding_sense(0), None);
    assert_eq!(engine.outstanding_sense(4), Some(4));
    let mut late = scene_latent(d, 10, 0);
    late.flags = LATENT_FLAG_SENSE_RESPONSE;
    assert_eq!(engine.on_latent(&late, &mut ws).msg.reject_code, RejectCode::SenseUnknownScene as u32);

    // Stored probes: at most decision_memory over all scenes, oldest first.
    let mut cfg = no_sense_config(&dir.path().join("y.mcap"));
    cfg.node.decision_memory = 2;
    let mut engine = Engine::new(&b, cfg).unwrap();
    let mut probed = Vec::new();
    let mut next = 0;
    for _ in 0..3 {
        let (_, act) = act_on_scene(&mut engine, &mut ws, d, 7, LATENT_FLAG_REENCODED, next..next + 300);
        next = act.seq + 1;
        assert!(matches!(engine.on_feedback(&probe_feedback(&act, 1)), FeedbackOutcome::Applied(_, Some(_))));
        probed.push(act.seq);
    }
    let mut fresh = scene_latent(d, next, 7);
    fresh.flags = LATENT_FLAG_REENCODED;
    let out = engine.on_latent(&fresh, &mut ws);
    assert_eq!(out.probe.unwrap().probes, probed[1..].to_vec());
    assert_eq!(out.record.latent_used.unwrap().probes, 2);
}
