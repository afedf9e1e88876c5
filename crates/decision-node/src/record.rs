//! The JSON records of the MCAP log (docs/decision-node.md, "The log"), one struct per channel,
//! and the `/ob/config` record ([`config_record`]).
//!
//! Floats: an `f32` is written as the shortest decimal that reads back to the
//! same `f32` (serde_json's `f32` formatting), an `f64` as the shortest decimal
//! for the `f64`; NaN and infinities, which JSON lacks, are the strings
//! `"nan"`, `"inf"`, `"-inf"`. Run-varying values (clock readings) live under
//! the `timing` key of each record, which replay ignores. The JSON Schemas of
//! the records are in `schemas/` and are written into the log.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::bundle::Bundle;
use crate::config::NodeConfig;
use crate::msg::{ACTION_DIM, FeedbackMsg, LatentMsg, MAX_CAND, MAX_LATENT_DIM};

/// An `f32` in the log's JSON spelling.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct J32(pub f32);

/// An `f64` in the log's JSON spelling.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct J64(pub f64);

fn non_finite_name(x: f64) -> &'static str {
    if x.is_nan() {
        "nan"
    } else if x > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

fn parse_non_finite(s: &str) -> Option<f64> {
    match s {
        "nan" => Some(f64::NAN),
        "inf" => Some(f64::INFINITY),
        "-inf" => Some(f64::NEG_INFINITY),
        _ => None,
    }
}

#[derive(Deserialize)]
#[serde(untagged)]
enum NumOrStr {
    Num(f64),
    Str(String),
}

fn de_float<'de, D: Deserializer<'de>>(de: D) -> Result<f64, D::Error> {
    match NumOrStr::deserialize(de)? {
        NumOrStr::Num(x) => Ok(x),
        NumOrStr::Str(s) => {
            parse_non_finite(&s).ok_or_else(|| serde::de::Error::custom(format!("{s:?} is not a number")))
        }
    }
}

impl Serialize for J32 {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() { ser.serialize_f32(self.0) } else { ser.serialize_str(non_finite_name(self.0 as f64)) }
    }
}

impl<'de> Deserialize<'de> for J32 {
    fn deserialize<D: Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        // serde_json (float_roundtrip) parses the decimal to the nearest f64;
        // the f32 cast of a shortest-f32 decimal gives the original f32 back
        // (checked by `f32_json_round_trip` over many values).
        de_float(de).map(|x| J32(x as f32))
    }
}

impl Serialize for J64 {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() { ser.serialize_f64(self.0) } else { ser.serialize_str(non_finite_name(self.0)) }
    }
}

impl<'de> Deserialize<'de> for J64 {
    fn deserialize<D: Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        de_float(de).map(J64)
    }
}

/// `f32` slice to log floats.
pub fn j32s(v: &[f32]) -> Vec<J32> {
    v.iter().map(|&x| J32(x)).collect()
}

/// Log floats to `f32`s.
pub fn f32s(v: &[J32]) -> Vec<f32> {
    v.iter().map(|x| x.0).collect()
}

/// Clock readings of an input record (CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct InputTiming {
    /// When the node took the message from iceoryx2.
    pub recv_ns: u64,
}

/// Clock readings of a decision record (CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct DecisionTiming {
    /// When the node took the latent from iceoryx2.
    pub recv_ns: u64,
    /// When the decision was published.
    pub publish_ns: u64,
    /// `publish_ns - recv_ns`.
    pub latency_ns: u64,
}

/// `/ob/latent`: a received [`LatentMsg`], its used entries only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentRecord {
    /// Fields of the message.
    pub seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Sender's stamp.
    pub stamp_ns: u64,
    /// As sent (may be out of range).
    pub latent_dim: u32,
    /// As sent (may be out of range).
    pub n_cand: u32,
    /// Views fused.
    pub view_count: u32,
    /// Flags.
    pub flags: u32,
    /// The first min(latent_dim, 64) entries.
    pub mu: Vec<J32>,
    /// The first min(latent_dim, 64) entries.
    pub logvar: Vec<J32>,
    /// The first min(n_cand, 32) rows, flattened (7 per row).
    pub cand: Vec<J32>,
    /// Clock readings.
    pub timing: InputTiming,
}

impl LatentRecord {
    /// The record of a message.
    pub fn of(m: &LatentMsg, recv_ns: u64) -> Self {
        let d = (m.latent_dim as usize).min(MAX_LATENT_DIM);
        let n = (m.n_cand as usize).min(MAX_CAND);
        Self {
            seq: m.seq,
            scene_id: m.scene_id,
            stamp_ns: m.stamp_ns,
            latent_dim: m.latent_dim,
            n_cand: m.n_cand,
            view_count: m.view_count,
            flags: m.flags,
            mu: j32s(&m.mu[..d]),
            logvar: j32s(&m.logvar[..d]),
            cand: m.cand[..n].iter().flatten().map(|&x| J32(x)).collect(),
            timing: InputTiming { recv_ns },
        }
    }

    /// The message again (unused entries zero).
    pub fn to_msg(&self) -> LatentMsg {
        let mut m = LatentMsg {
            seq: self.seq,
            scene_id: self.scene_id,
            stamp_ns: self.stamp_ns,
            latent_dim: self.latent_dim,
            n_cand: self.n_cand,
            view_count: self.view_count,
            flags: self.flags,
            ..LatentMsg::default()
        };
        for (dst, src) in m.mu.iter_mut().zip(&self.mu) {
            *dst = src.0;
        }
        for (dst, src) in m.logvar.iter_mut().zip(&self.logvar) {
            *dst = src.0;
        }
        for (i, x) in self.cand.iter().enumerate().take(MAX_CAND * ACTION_DIM) {
            m.cand[i / ACTION_DIM][i % ACTION_DIM] = x.0;
        }
        m
    }
}

/// `/ob/feedback`: a received [`FeedbackMsg`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeedbackRecord {
    /// Decision the feedback is for.
    pub decision_seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Sender's stamp.
    pub stamp_ns: u64,
    /// As sent (may be out of range).
    pub success: u8,
    /// Margin.
    pub margin: J32,
    /// Slip.
    pub slip: J32,
    /// Flags.
    pub flags: u32,
    /// Clock readings.
    pub timing: InputTiming,
}

impl FeedbackRecord {
    /// The record of a message.
    pub fn of(m: &FeedbackMsg, recv_ns: u64) -> Self {
        Self {
            decision_seq: m.decision_seq,
            scene_id: m.scene_id,
            stamp_ns: m.stamp_ns,
            success: m.success,
            margin: J32(m.margin),
            slip: J32(m.slip),
            flags: m.flags,
            timing: InputTiming { recv_ns },
        }
    }

    /// The message again.
    pub fn to_msg(&self) -> FeedbackMsg {
        FeedbackMsg {
            decision_seq: self.decision_seq,
            scene_id: self.scene_id,
            stamp_ns: self.stamp_ns,
            success: self.success,
            pad: [0; 3],
            margin: self.margin.0,
            slip: self.slip.0,
            flags: self.flags,
        }
    }
}

/// The seeded streams of one decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RngRecord {
    /// Node seed (key of the latent-sample stream).
    pub seed: u64,
    /// Stream id (= decision seq).
    pub stream: u64,
    /// Latent samples drawn.
    pub k: u32,
    /// Key of the candidate stream (`seed ^ RHO_KEY_TAG`), when rho was sampled.
    pub cand_key: Option<u64>,
}

/// `/ob/decision`: everything the node decided for one latent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecisionRecord {
    /// Latent seq.
    pub seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Echoed stamp.
    pub stamp_ns: u64,
    /// Verdict code.
    pub verdict: u32,
    /// Verdict name.
    pub verdict_name: String,
    /// Reject code (0 = none).
    pub reject_code: u32,
    /// Reject name, when rejected.
    pub reject_name: Option<String>,
    /// Chosen candidate or -1.
    pub action_index: i32,
    /// Viewpoint or -1.
    pub viewpoint: i32,
    /// |A_filt|.
    pub n_filtered: u32,
    /// Candidates scored.
    pub n_cand: u32,
    /// Chosen action.
    pub action: Vec<J32>,
    /// s of the reported candidate.
    pub s: J32,
    /// v of the reported candidate.
    pub v: J32,
    /// U.
    pub u: J32,
    /// q_hat at the level used (the f64 threshold).
    pub q_hat: J64,
    /// The ACI level used (f64).
    pub alpha_t: f64,
    /// `"message"`, `"rho"`, or `"none"` (rejected).
    pub candidates: String,
    /// The candidates drawn from rho (empty when they came with the message).
    pub cand: Vec<J32>,
    /// s per candidate.
    pub cand_s: Vec<J32>,
    /// v per candidate.
    pub cand_v: Vec<J32>,
    /// Indices of the singleton-filtered set.
    pub filtered: Vec<u32>,
    /// Scene's remaining sensing budget after this decision.
    pub sense_budget_left: u32,
    /// alpha_omega(mu, logvar, b) for every viewpoint b on the latent used
    /// (sense verdicts only, else empty).
    pub alpha: Vec<J32>,
    /// For a `SENSE_RESPONSE` latent: the seq of the sense verdict it answers.
    pub sense_response_to: Option<u64>,
    /// The latent the decision was scored on (null when rejected).
    pub latent_used: Option<LatentUsedRecord>,
    /// The seeded streams.
    pub rng: RngRecord,
    /// The published DecisionMsg, 96 bytes as lower-case hex (bit-exact).
    pub payload: String,
    /// Clock readings.
    pub timing: DecisionTiming,
}

/// The latent a decision was scored on (docs/sensing.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentUsedRecord {
    /// `"message"` (the latent as received), `"persisted"` (the scene's
    /// latent after its probes) or `"reassimilated"` (a new prior with the
    /// scene's stored probes re-assimilated).
    pub source: String,
    /// Probes the latent carries (0 for `"message"`).
    pub probes: u32,
    /// Mean, d values (empty for `"message"`: the `/ob/latent` record has it).
    pub mu: Vec<J32>,
    /// Log-variance, d values (empty for `"message"`).
    pub logvar: Vec<J32>,
}

/// `/ob/probe`: one update of a scene's persisted latent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeRecord {
    /// `"probe"` (a `PROBE` feedback was assimilated) or `"reassimilated"`
    /// (a new prior; the scene's stored probes were assimilated again).
    pub kind: String,
    /// The feedback's `decision_seq` (probe) or the new prior's latent seq.
    pub seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Decision seqs of the probes assimilated, in order; each is the
    /// ChaCha20 stream of its update (key: the node seed).
    pub probes: Vec<u64>,
    /// Node seed.
    pub seed: u64,
    /// Gradient steps per probe.
    pub steps: usize,
    /// Samples per step.
    pub samples: usize,
    /// Step size.
    pub step_size: J32,
    /// Trust radius.
    pub trust_radius: J32,
    /// KL weight (1).
    pub lambda: J32,
    /// The prior the first probe started from.
    pub prior_mu: Vec<J32>,
    /// Its log-variance.
    pub prior_logvar: Vec<J32>,
    /// The persisted latent's mean after the update.
    pub mu: Vec<J32>,
    /// Its log-variance.
    pub logvar: Vec<J32>,
    /// Objective before each step of the last probe's update.
    pub losses: Vec<J64>,
    /// ||mu' - mu|| of the last probe's update.
    pub mean_shift: J64,
    /// Why the update failed (the persisted latent is then unchanged), if it did.
    pub error: Option<String>,
}

/// `/ob/aci`: one feedback-driven level update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AciRecord {
    /// Decision the feedback was for.
    pub decision_seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Executed candidate.
    pub action_index: i32,
    /// Its s at decision time.
    pub s_exec: J32,
    /// q_hat used by the decision.
    pub q_hat_decision: J64,
    /// Level used by the decision.
    pub alpha_decision: f64,
    /// Calibration protocol.
    pub protocol: String,
    /// C(o, a*) at the decision's q_hat (`empty`, `zero`, `one`, `both`).
    pub prediction_set: String,
    /// Observed success.
    pub success: u8,
    /// err_t.
    pub err: bool,
    /// The ACI step (absent when `aci.enabled = false`).
    pub step: Option<conformal::AciStep>,
    /// Level the next decision uses.
    pub alpha_next: f64,
}

/// `/ob/reject`: one rejected input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RejectRecord {
    /// `latent` or `feedback`.
    pub kind: String,
    /// Latent seq or feedback decision_seq.
    pub seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Reject code.
    pub code: u32,
    /// Reject name.
    pub name: String,
    /// What exactly was wrong.
    pub detail: String,
    /// Rejects so far.
    pub count_total: u64,
    /// Rejects with this code so far.
    pub count_code: u64,
}

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(char::from(b"0123456789abcdef"[(b >> 4) as usize]));
        s.push(char::from(b"0123456789abcdef"[(b & 15) as usize]));
    }
    s
}

/// Bytes of lower-case hex.
pub fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok()).collect()
}

/// The `/ob/config` record of a resolved config ([`crate::config::NodeConfig::resolve`];
/// `tau_u_source` is what it returned: `config` or `bundle`).
pub fn config_record(bundle: &Bundle, cfg: &NodeConfig, tau_u_source: &str) -> serde_json::Value {
    let cal = &bundle.calibration;
    serde_json::json!({
        "format": "ob.log.v1",
        "node_version": env!("CARGO_PKG_VERSION"),
        "seed": cfg.node.seed,
        "config": serde_json::to_value(cfg).unwrap_or(serde_json::Value::Null),
        "bundle": {
            "dir": bundle.dir.display().to_string(),
            "manifest": bundle.manifest,
            "manifest_sha256": bundle.manifest_sha256,
            "calibration_sha256": bundle.calibration_sha256,
            "calibration": {"alpha": cal.alpha(), "protocol": cal.protocol().as_str(), "n": cal.n(), "bundle_hash": cal.bundle_hash()},
            "latent_dim": bundle.head.latent_dim(),
            "head_parameters": bundle.head.n_parameters(),
        },
        "sensing": sensing_record(bundle, cfg, tau_u_source),
        "message_types": crate::msg::layout(),
    })
}

/// The `sensing` part of the `/ob/config` record: whether sense verdicts can
/// be issued (the bundle has acquisition files) and the regressor loaded.
pub fn sensing_record(bundle: &Bundle, cfg: &NodeConfig, tau_u_source: &str) -> serde_json::Value {
    let mut rec = sensing_enabled_record(bundle, cfg);
    // Where decision.tau_u came from, and the bundle's recorded threshold (null without sensing.json).
    rec["tau_u"] = serde_json::json!({
        "value": cfg.decision.tau_u.value(),
        "source": tau_u_source,
        "bundle_record": bundle.sensing.as_ref().map(|s| serde_json::json!({
            "sha256": s.sha256,
            "record": s.record,
        })),
    });
    rec
}

fn sensing_enabled_record(bundle: &Bundle, cfg: &NodeConfig) -> serde_json::Value {
    match &bundle.acquisition {
        Some(acq) => serde_json::json!({
            "enabled": true,
            "reason": "bundle has acquisition.json + acquisition.safetensors",
            "n_viewpoints": acq.n_viewpoints(),
            "acquisition": {
                "latent_dim": acq.latent_dim(),
                "hidden": acq.spec().hidden,
                "config_hash": acq.spec().config_hash,
                "parameters": acq.n_parameters(),
                "sha256": {
                    "acquisition.json": bundle.manifest.pointer("/files/acquisition.json"),
                    "acquisition.safetensors": bundle.manifest.pointer("/files/acquisition.safetensors"),
                },
            },
            "probe_enabled": cfg.probe.enabled,
        }),
        None => serde_json::json!({
            "enabled": false,
            "reason": "the bundle has no acquisition files: no sense verdict is issued",
            "n_viewpoints": cfg.decision.n_viewpoints,
            "acquisition": null,
            "probe_enabled": cfg.probe.enabled,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_json_round_trip() {
        // Shortest-f32 decimal -> f64 parse -> f32 must give the same bits.
        let mut x: u32 = 0x9E37_79B9;
        let check = |bits: u32| {
            let v = f32::from_bits(bits);
            if !v.is_finite() {
                return;
            }
            let text = serde_json::to_string(&J32(v)).unwrap();
            let back: J32 = serde_json::from_str(&text).unwrap();
            assert_eq!(back.0.to_bits(), v.to_bits(), "{v:e} -> {text}");
        };
        for _ in 0..300_000 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            check(x);
        }
        for bits in [0, 1, 0x007f_ffff, 0x0080_0000, 0x7f7f_ffff, 0x3dcc_cccd, 0x8000_0000] {
            check(bits);
        }
        let text = serde_json::to_string(&vec![J32(f32::NAN), J32(f32::INFINITY), J32(-f32::INFINITY)]).unwrap();
        assert_eq!(text, r#"["nan","inf","-inf"]"#);
        let back: Vec<J32> = serde_json::from_str(&text).unwrap();
        assert!(back[0].0.is_nan() && back[1].0 == f32::INFINITY);
        assert_eq!(serde_json::to_string(&J32(0.1)).unwrap(), "0.1");
    }

    #[test]
    fn hex_round_trip() {
        let b = [0_u8, 1, 0xab, 0xff];
        assert_eq!(hex(&b), "0001abff");
        assert_eq!(unhex("0001abff").unwrap(), b);
        assert!(unhex("0g").is_none());
    }
}
