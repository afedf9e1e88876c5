//! Shared helpers of the integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use decision_node::bench::synthetic_latent;
use decision_node::msg::{DecisionMsg, FeedbackMsg, LatentMsg, Verdict};
use decision_node::session::Session;
use decision_node::{Bundle, NodeConfig};

pub fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/bundle-tiny")
}

pub fn bundle() -> Bundle {
    Bundle::load(fixture_dir(), None).unwrap()
}

/// A small config (K = 8 keeps debug builds quick) logging to `log`.
pub fn config(log: &Path, threads: usize) -> NodeConfig {
    let mut cfg = NodeConfig::default();
    cfg.decision.k = 8;
    cfg.decision.tau_u = decision_node::config::TauU::Value(0.05);
    cfg.node.seed = 42;
    cfg.node.threads = threads;
    cfg.node.log = log.to_path_buf();
    cfg.node.flush_every = 16;
    cfg
}

/// Message candidates inside the default action space (top-down, like rho).
pub fn with_candidates(mut m: LatentMsg, n: usize) -> LatentMsg {
    m.n_cand = n as u32;
    for j in 0..n {
        let t = j as f32 / n as f32;
        m.cand[j] =
            [0.05 * t - 0.025, 0.02 - 0.04 * t, 0.03 + 0.05 * t, 0.0, std::f32::consts::PI, 0.0, 0.03 + 0.04 * t];
    }
    m
}

/// One input of a scripted session.
#[derive(Clone, Copy)]
pub enum Input {
    Latents(usize, usize), // [start, end) seqs, delivered as one burst
    Feedback(FeedbackMsg),
    FeedbackForActed, // feedback for every acted decision so far without one
}

/// A mixed script: bursts of latents (candidates from rho and from the
/// message, a few malformed), feedback for the acted ones, bad feedback.
pub fn script() -> Vec<Input> {
    let mut v = Vec::new();
    let mut seq = 0;
    for burst in 0..8 {
        let n = 1 + burst % 4;
        v.push(Input::Latents(seq, seq + n));
        seq += n;
        v.push(Input::FeedbackForActed);
    }
    v.push(Input::Feedback(FeedbackMsg { decision_seq: 9999, scene_id: 1, success: 1, ..Default::default() }));
    v.push(Input::Feedback(FeedbackMsg { decision_seq: 0, scene_id: 0, success: 7, ..Default::default() }));
    v.push(Input::Latents(seq, seq + 3));
    v.push(Input::FeedbackForActed);
    v
}

pub fn latent_for(d: usize, seq: usize) -> LatentMsg {
    let mut m = synthetic_latent(d, seq as u64);
    m.scene_id = (seq / 3) as u64;
    if seq % 3 == 1 {
        m = with_candidates(m, 4 + seq % 5);
    }
    if seq == 5 {
        m.mu[3] = f32::NAN; // rejected: non_finite_latent
    }
    if seq == 11 {
        m.latent_dim = 65; // rejected: latent_dim
    }
    m
}

/// Runs a script through a session; returns every published message.
pub fn run_script(bundle: &Bundle, cfg: NodeConfig) -> Vec<DecisionMsg> {
    let d = bundle.head.latent_dim();
    let mut session = Session::create(bundle, cfg).unwrap();
    let mut published: Vec<DecisionMsg> = Vec::new();
    let mut fed_back = std::collections::BTreeSet::new();
    for input in script() {
        let mut sink = |m: DecisionMsg| -> decision_node::Result<()> {
            published.push(m);
            Ok(())
        };
        match input {
            Input::Latents(a, b) => {
                let batch: Vec<_> = (a..b).map(|s| (latent_for(d, s), 1_000 + s as u64)).collect();
                session.latents(&batch, &mut sink).unwrap();
            }
            Input::Feedback(f) => session.feedback(&f, 7, &mut sink).unwrap(),
            Input::FeedbackForActed => {
                let acted: Vec<DecisionMsg> = published
                    .iter()
                    .filter(|d| d.verdict == Verdict::Act as u32 && !fed_back.contains(&d.seq))
                    .copied()
                    .collect();
                for d in acted {
                    fed_back.insert(d.seq);
                    let f = FeedbackMsg {
                        decision_seq: d.seq,
                        scene_id: d.scene_id,
                        success: u8::from(d.seq % 4 != 3),
                        margin: 0.01,
                        slip: 0.0,
                        ..Default::default()
                    };
                    let mut sink = |m: DecisionMsg| -> decision_node::Result<()> {
                        published.push(m);
                        Ok(())
                    };
                    session.feedback(&f, 9, &mut sink).unwrap();
                }
            }
        }
    }
    session.finish().unwrap();
    published
}

pub fn bytes(msgs: &[DecisionMsg]) -> Vec<u8> {
    msgs.iter().flat_map(|m| decision_node::msg::bytes_of(m).to_vec()).collect()
}
