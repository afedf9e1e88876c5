//! The golden log (`tests/fixtures/golden-log/`, the named regression
//! `replay_golden_log`, issue 16): a small bundle and an MCAP log of a few
//! hundred decisions that the node wrote once, committed, and replayed bit for
//! bit by `cargo test` on whatever machine runs it, on 1 and 2 threads and
//! with each kernel path the CPU has forced, so that a log written on one
//! machine is checked to replay on another.
//!
//! [`write`] writes both: the bundle ([`bundle_files`]: a generated head at
//! d = 16 whose layer widths are not multiples of the vector widths, an
//! acquisition regressor over 8 viewpoints, a synthetic calibration; about
//! 30 KB) and the log of a scripted closed loop ([`script`] through a
//! [`Session`], the serving loop's own code): per scene a first latent
//! (candidates from rho or the message), the `SENSE_RESPONSE` latent after a
//! sense verdict, feedback for acted decisions with a `PROBE` feedback on
//! some scenes followed by a latent decided on the persisted latent and a
//! re-encoded latent (re-assimilation), a few malformed latents and bad
//! feedback. `tests/fixtures/make_golden_log.sh` runs it (the
//! `make_golden_log` example); the bundle bytes depend only on this file,
//! the log's bits on the head's arithmetic, so the log must be regenerated
//! when the kernels' summation order changes.

use std::path::Path;

use crate::bundle::Bundle;
use crate::clock::monotonic_ns;
use crate::config::NodeConfig;
use crate::error::{Error, Result};
use crate::harness::{generated_bundle, manifest, write_bundle};
use crate::msg::{
    DecisionMsg, FEEDBACK_FLAG_PROBE, FeedbackMsg, LATENT_FLAG_REENCODED, LATENT_FLAG_SENSE_RESPONSE, LatentMsg,
    Verdict,
};
use crate::session::Session;

/// Latent dimension of the golden bundle.
pub const D: usize = 16;
/// Viewpoints of its acquisition regressor.
pub const N_VIEWPOINTS: usize = 8;
/// Scenes of the script.
pub const N_SCENES: u64 = 120;
/// The log's file name inside the fixture folder.
pub const LOG: &str = "golden.mcap";
/// The bundle's folder inside the fixture folder.
pub const BUNDLE: &str = "bundle";

const OUTPUTS: &str =
    r#"["success_logit", "margin_mean", "margin_log_std", "slip_zero_logit", "slip_log_mean", "slip_log_std"]"#;

/// `head.json`: widths 24, 40 (action), 40, 36 (trunk): tails for 8- and 16-wide vectors.
pub fn head_json() -> String {
    format!(
        r#"{{"schema_version": 1, "latent_dim": {D}, "action_dim": 7, "hidden": 40, "action_layers": [24, 40],
"trunk_layers": [40, 36], "activation": "silu", "action_mean": [0.0, 0.0, 0.06, 0.0, 0.0, 0.0, 0.05],
"action_std": [0.05, 0.05, 0.04, 1.8, 1.8, 1.8, 0.02], "outputs": {OUTPUTS}, "config_hash": "golden-log"}}
"#
    )
}

/// `acquisition.json`.
pub fn acquisition_spec_json() -> String {
    format!(
        r#"{{"schema_version": 1, "latent_dim": {D}, "n_viewpoints": {N_VIEWPOINTS}, "hidden": [12],
"activation": "silu", "input": ["mu", "logvar", "viewpoint_one_hot"], "target": "ig_true", "config_hash": "golden-log"}}
"#
    )
}

/// The bundle's files with the manifest last (one-per-scene calibration,
/// alpha 0.2, 60 scores in [0, 0.6)).
///
/// # Errors
/// When the crates refuse the generated layout (a bug of this function).
pub fn bundle_files() -> Result<Vec<(String, Vec<u8>)>> {
    let mut files = generated_bundle(head_json(), acquisition_spec_json(), (60, 0.6), (0x901d_0001, 0x901d_0002))?;
    let m = manifest(&files);
    files.push((outcome_head::bundle::MANIFEST.into(), m));
    Ok(files)
}

/// The config the log is written with.
pub fn config(log: &Path) -> NodeConfig {
    let mut cfg = NodeConfig::default();
    cfg.node.log = log.to_path_buf();
    cfg.node.seed = 2024;
    cfg.node.flush_every = 64;
    cfg.decision.k = 8;
    cfg.decision.n_a = 6;
    cfg.decision.tau_u = crate::config::TauU::Value(0.02);
    cfg.decision.n_viewpoints = N_VIEWPOINTS as u32;
    cfg.probe.steps = 3;
    cfg.probe.samples = 8;
    cfg
}

/// xorshift64 step (the script's only randomness).
fn next(x: &mut u64) -> u64 {
    *x ^= *x << 13;
    *x ^= *x >> 7;
    *x ^= *x << 17;
    *x
}

fn uniform(x: &mut u64) -> f32 {
    (next(x) >> 40) as f32 / (1_u64 << 24) as f32
}

/// A latent of `scene` with its seeded mu and a logvar whose level varies
/// by scene (so U, and whether the node senses, varies too).
fn scene_latent(scene: u64, seq: u64, flags: u32, shift: f32) -> LatentMsg {
    let mut x = 0x5ce0_0000 ^ (scene.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let level = -3.0 + 3.0 * (scene % 5) as f32 / 4.0;
    let mut m = LatentMsg {
        seq,
        scene_id: scene,
        stamp_ns: 1_000 * seq,
        latent_dim: D as u32,
        view_count: 1 + u32::from(flags & LATENT_FLAG_SENSE_RESPONSE != 0),
        flags,
        ..LatentMsg::default()
    };
    for j in 0..D {
        m.mu[j] = 1.5 * (uniform(&mut x) - 0.5) + shift;
        m.logvar[j] = level + 0.5 * (uniform(&mut x) - 0.5) - 2.0 * shift.abs();
    }
    if scene % 2 == 1 {
        let n = 4 + (scene % 3) as usize;
        m.n_cand = n as u32;
        for j in 0..n {
            let t = j as f32 / n as f32;
            m.cand[j] =
                [0.06 * t - 0.03, 0.02 - 0.04 * t, 0.03 + 0.05 * t, 0.0, std::f32::consts::PI, 0.0, 0.03 + 0.04 * t];
        }
    }
    m
}

/// Runs the script through `session`: the inputs are chosen from the
/// answers (a sense verdict gets its `SENSE_RESPONSE`, an act its
/// feedback), as a sensor node would. Returns every published message.
///
/// # Errors
/// Session (log) errors.
pub fn script(session: &mut Session) -> Result<Vec<DecisionMsg>> {
    let mut published: Vec<DecisionMsg> = Vec::new();
    let mut seq = 0_u64;
    let mut x = 0x901d_5eed_u64;
    let mut probes = 0;
    let latent = |session: &mut Session, m: LatentMsg, out: &mut Vec<DecisionMsg>| {
        let mut got = None;
        session.latents(&[(m, monotonic_ns())], &mut |d| {
            got = Some(d);
            Ok(())
        })?;
        let d = got.ok_or_else(|| Error::Ipc(format!("latent {} got no answer", m.seq)))?;
        out.push(d);
        Ok::<DecisionMsg, Error>(d)
    };
    let feedback = |session: &mut Session, f: FeedbackMsg, out: &mut Vec<DecisionMsg>| {
        session.feedback(&f, monotonic_ns(), &mut |d| {
            out.push(d);
            Ok(())
        })
    };
    for scene in 0..N_SCENES {
        let mut d = latent(session, scene_latent(scene, seq, 0, 0.0), &mut published)?;
        seq += 1;
        if d.verdict == Verdict::Sense as u32 {
            let m = scene_latent(scene, seq, LATENT_FLAG_SENSE_RESPONSE, 0.1);
            d = latent(session, m, &mut published)?;
            seq += 1;
        }
        if d.verdict != Verdict::Act as u32 {
            continue;
        }
        let probe = scene % 4 == 1;
        let f = FeedbackMsg {
            decision_seq: d.seq,
            scene_id: scene,
            stamp_ns: 1_000 * d.seq + 500,
            success: u8::from(uniform(&mut x) < d.s),
            margin: 0.004 * (uniform(&mut x) - 0.3),
            slip: if uniform(&mut x) < 0.5 { 0.0 } else { 0.002 * uniform(&mut x) },
            flags: if probe { FEEDBACK_FLAG_PROBE } else { 0 },
            ..FeedbackMsg::default()
        };
        feedback(session, f, &mut published)?;
        if probe {
            probes += 1;
            // Decided on the persisted latent; then a re-encoded prior (re-assimilation).
            latent(session, scene_latent(scene, seq, 0, 0.0), &mut published)?;
            seq += 1;
            if probes % 2 == 1 {
                latent(session, scene_latent(scene, seq, LATENT_FLAG_REENCODED, -0.05), &mut published)?;
                seq += 1;
            }
        }
        if scene % 30 == 7 {
            let mut bad = scene_latent(scene, seq, 0, 0.0);
            bad.mu[2] = f32::NAN;
            latent(session, bad, &mut published)?;
            seq += 1;
            let dup = FeedbackMsg { decision_seq: d.seq, scene_id: scene, success: 1, ..FeedbackMsg::default() };
            feedback(session, dup, &mut published)?;
            let unknown = FeedbackMsg { decision_seq: 1 << 40, scene_id: scene, success: 0, ..FeedbackMsg::default() };
            feedback(session, unknown, &mut published)?;
        }
    }
    // An out-of-space candidate (reject 6).
    let mut m = scene_latent(N_SCENES, seq, 0, 0.0);
    m.n_cand = 1;
    m.cand[0] = [5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03];
    latent(session, m, &mut published)?;
    Ok(published)
}

/// Writes the fixture into `dir`: the bundle in `dir/bundle`, the log at
/// `dir/golden.mcap`. Returns the log's `inspect` summary.
///
/// # Errors
/// I/O, bundle, session or log errors; [`Error::Ipc`] when the script does
/// not exercise every path the fixture promises (a sense verdict, a probe, a
/// re-assimilation, ACI steps, acts, abstentions, rejects).
pub fn write(dir: &Path) -> Result<serde_json::Value> {
    let bundle_dir = dir.join(BUNDLE);
    write_bundle(&bundle_dir, &bundle_files()?)?;
    let bundle = Bundle::load(&bundle_dir, None)?;
    let log = dir.join(LOG);
    let mut session = Session::create(&bundle, config(&log))?;
    script(&mut session)?;
    session.finish()?;
    let summary = crate::replay::inspect(&crate::log::read_log(&log)?);
    let n = |p: &str| summary.pointer(p).and_then(serde_json::Value::as_u64).unwrap_or(0);
    for (what, path) in [
        ("act", "/verdicts/act"),
        ("abstain", "/verdicts/abstain"),
        ("sense", "/verdicts/sense"),
        ("rejected", "/verdicts/rejected"),
        ("ACI step", "/feedback_applied"),
        ("probe", "/probe_updates"),
        ("re-assimilation", "/reassimilations"),
        ("decision on a persisted latent", "/decisions_on_persisted_latents"),
    ] {
        if n(path) == 0 {
            return Err(Error::Ipc(format!("the golden script has no {what}: {summary}")));
        }
    }
    Ok(summary)
}
