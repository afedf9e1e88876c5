//! The JSON records of the MCAP log (docs/decision-node.md, "The log"), one struct per channel,
//! and the `/ob/config` record ([`ConfigRecord`], [`config_record`]).
//!
//! Floats follow the project's convention, implemented once in
//! [`conformal::jsonfloat`]: a finite `f32` is written as the shortest decimal
//! that reads back to the same `f32`, a finite `f64` as the shortest decimal
//! for the `f64`; NaN and infinities, which JSON lacks, are the strings
//! `"nan"`, `"inf"`, `"-inf"`, and a reader accepts a number or exactly those
//! strings. Run-varying values (clock readings) live under the `timing` key of
//! each record, which replay ignores. The JSON Schema of every channel is
//! derived from these types (`#[derive(JsonSchema)]`, [`crate::schema`]),
//! written into the log, and committed under `schemas/` (checked for drift).

use schemars::{JsonSchema, Schema, SchemaGenerator, json_schema};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::bundle::Bundle;
use crate::config::NodeConfig;
use crate::msg::{ACTION_DIM, FeedbackMsg, LatentMsg, MAX_CAND, MAX_LATENT_DIM, RejectCode, Verdict};

/// An `f32` in the log's JSON spelling ([`conformal::jsonfloat::f32`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct J32(pub f32);

/// An `f64` in the log's JSON spelling ([`conformal::jsonfloat`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct J64(pub f64);

impl Serialize for J32 {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        conformal::jsonfloat::f32::serialize(&self.0, ser)
    }
}

impl<'de> Deserialize<'de> for J32 {
    fn deserialize<D: Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        conformal::jsonfloat::f32::deserialize(de).map(J32)
    }
}

impl Serialize for J64 {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        conformal::jsonfloat::serialize(&self.0, ser)
    }
}

impl<'de> Deserialize<'de> for J64 {
    fn deserialize<D: Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        conformal::jsonfloat::deserialize(de).map(J64)
    }
}

impl JsonSchema for J32 {
    fn inline_schema() -> bool {
        true
    }
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "J32".into()
    }
    fn json_schema(generator: &mut SchemaGenerator) -> Schema {
        conformal::jsonfloat::f32::json_schema(generator)
    }
}

impl JsonSchema for J64 {
    fn inline_schema() -> bool {
        true
    }
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "J64".into()
    }
    fn json_schema(generator: &mut SchemaGenerator) -> Schema {
        conformal::jsonfloat::json_schema(generator)
    }
}

/// `{"enum": names}`.
fn names_schema(names: &[&str]) -> Schema {
    json_schema!({ "type": "string", "enum": names })
}

fn verdict_codes(_: &mut SchemaGenerator) -> Schema {
    json_schema!({ "type": "integer", "enum": Verdict::ALL.map(|v| v as u32) })
}

fn verdict_names(_: &mut SchemaGenerator) -> Schema {
    names_schema(&Verdict::ALL.map(Verdict::name))
}

fn reject_name_or_null(_: &mut SchemaGenerator) -> Schema {
    let mut names: Vec<serde_json::Value> = RejectCode::ALL.iter().map(|c| c.name().into()).collect();
    names.push(serde_json::Value::Null);
    json_schema!({ "enum": names })
}

fn reject_names(_: &mut SchemaGenerator) -> Schema {
    names_schema(&RejectCode::ALL.map(RejectCode::name))
}

fn reject_codes(_: &mut SchemaGenerator) -> Schema {
    json_schema!({ "type": "integer", "enum": RejectCode::ALL.map(|c| c as u32) })
}

fn reject_code_or_none(_: &mut SchemaGenerator) -> Schema {
    let mut codes: Vec<u32> = RejectCode::ALL.iter().map(|&c| c as u32).collect();
    codes.insert(0, 0);
    json_schema!({ "type": "integer", "enum": codes })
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema, Default)]
pub struct InputTiming {
    /// When the node took the message from iceoryx2.
    pub recv_ns: u64,
}

/// Clock readings of a decision record (CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema, Default)]
pub struct DecisionTiming {
    /// When the node took the latent from iceoryx2.
    pub recv_ns: u64,
    /// When the decision was published.
    pub publish_ns: u64,
    /// `publish_ns - recv_ns`.
    pub latency_ns: u64,
}

/// `/ob/latent`: a received [`LatentMsg`], its used entries only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    /// Flags: bit 0 PRIOR_REENCODED, bit 1 SENSE_RESPONSE (docs/sensing.md).
    pub flags: u32,
    /// The first min(latent_dim, 64) entries.
    #[schemars(length(max = MAX_LATENT_DIM))]
    pub mu: Vec<J32>,
    /// The first min(latent_dim, 64) entries.
    #[schemars(length(max = MAX_LATENT_DIM))]
    pub logvar: Vec<J32>,
    /// The first min(n_cand, 32) rows, flattened (7 per row).
    #[schemars(length(max = MAX_CAND * ACTION_DIM))]
    pub cand: Vec<J32>,
    /// Run-varying clock readings; replay ignores them.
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    /// Flags: bit 0 PROBE (docs/sensing.md).
    pub flags: u32,
    /// Run-varying clock readings; replay ignores them.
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DecisionRecord {
    /// Latent seq.
    pub seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Echoed stamp.
    pub stamp_ns: u64,
    /// Verdict code.
    #[schemars(schema_with = "verdict_codes")]
    pub verdict: u32,
    /// Verdict name.
    #[schemars(schema_with = "verdict_names")]
    pub verdict_name: String,
    /// Reject code (0 = none).
    #[schemars(schema_with = "reject_code_or_none")]
    pub reject_code: u32,
    /// Reject name, when rejected.
    #[schemars(schema_with = "reject_name_or_null")]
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
    #[schemars(length(equal = ACTION_DIM))]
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
    #[schemars(extend("enum" = ["message", "rho", "none"]))]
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
    #[schemars(regex(pattern = r"^[0-9a-f]{192}$"))]
    pub payload: String,
    /// Clock readings.
    pub timing: DecisionTiming,
}

/// The latent a decision was scored on (docs/sensing.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LatentUsedRecord {
    /// `"message"` (the latent as received), `"persisted"` (the scene's
    /// latent after its probes) or `"reassimilated"` (a new prior with the
    /// scene's stored probes re-assimilated).
    #[schemars(extend("enum" = ["message", "persisted", "reassimilated"]))]
    pub source: String,
    /// Probes the latent carries (0 for `"message"`).
    pub probes: u32,
    /// Mean, d values (empty for `"message"`: the `/ob/latent` record has it).
    pub mu: Vec<J32>,
    /// Log-variance, d values (empty for `"message"`).
    pub logvar: Vec<J32>,
}

/// `/ob/probe`: one update of a scene's persisted latent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ProbeRecord {
    /// `"probe"` (a `PROBE` feedback was assimilated) or `"reassimilated"`
    /// (a new prior; the scene's stored probes were assimilated again).
    #[schemars(extend("enum" = ["probe", "reassimilated"]))]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    #[schemars(with = "conformal::Protocol")]
    pub protocol: String,
    /// C(o, a*) at the decision's q_hat (`empty`, `zero`, `one`, `both`).
    #[schemars(extend("enum" = ["empty", "zero", "one", "both"]))]
    pub prediction_set: String,
    /// Observed success.
    #[schemars(range(max = 1))]
    pub success: u8,
    /// err_t.
    pub err: bool,
    /// The ACI step (absent when `aci.enabled = false`).
    pub step: Option<conformal::AciStep>,
    /// Level the next decision uses.
    pub alpha_next: f64,
}

/// `/ob/reject`: one rejected input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RejectRecord {
    /// `latent` or `feedback`.
    #[schemars(extend("enum" = ["latent", "feedback"]))]
    pub kind: String,
    /// Latent seq or feedback decision_seq.
    pub seq: u64,
    /// Scene.
    pub scene_id: u64,
    /// Reject code.
    #[schemars(schema_with = "reject_codes")]
    pub code: u32,
    /// Reject name.
    #[schemars(schema_with = "reject_names")]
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

/// `/ob/config`: written once, first: the full node config, the bundle, the
/// seed, sensing and the message layout. Built by [`ConfigRecord::of`] and
/// logged through [`config_record`] (a [`serde_json::Value`], so its keys are
/// sorted).
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct ConfigRecord {
    /// The log format.
    #[schemars(extend("const" = LOG_FORMAT))]
    pub format: &'static str,
    /// The node's crate version.
    pub node_version: &'static str,
    /// `node.seed`.
    pub seed: u64,
    /// The resolved node config (`replay` rebuilds the node from it).
    pub config: NodeConfig,
    /// The bundle.
    pub bundle: BundleRecord,
    /// Sense verdicts are issued only with the bundle's acquisition files (docs/sensing.md).
    pub sensing: SensingRecord,
    /// The message layout (`schemas/messages.layout.json`).
    #[schemars(schema_with = "any_object")]
    pub message_types: serde_json::Value,
}

/// The `format` of the `/ob/config` record.
pub const LOG_FORMAT: &str = "ob.log.v1";

fn any_object(_: &mut SchemaGenerator) -> Schema {
    json_schema!({ "type": "object" })
}

fn any_object_or_null(_: &mut SchemaGenerator) -> Schema {
    json_schema!({ "type": ["object", "null"] })
}

/// The `bundle` part of the `/ob/config` record.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct BundleRecord {
    /// The bundle folder.
    pub dir: String,
    /// Its `manifest.json`.
    #[schemars(schema_with = "any_object")]
    pub manifest: serde_json::Value,
    /// SHA-256 of `manifest.json`.
    pub manifest_sha256: String,
    /// SHA-256 of the calibration file used.
    pub calibration_sha256: String,
    /// The calibration used.
    pub calibration: CalibrationRecord,
    /// The head's latent dimension.
    pub latent_dim: usize,
    /// The head's parameter count.
    pub head_parameters: usize,
}

/// The calibration in the `/ob/config` record.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct CalibrationRecord {
    /// Target miscoverage.
    pub alpha: f64,
    /// Protocol.
    #[schemars(with = "conformal::Protocol")]
    pub protocol: &'static str,
    /// Calibration scores.
    pub n: usize,
    /// The bundle hash recorded in the calibration file.
    pub bundle_hash: Option<String>,
}

/// The `sensing` part of the `/ob/config` record: whether sense verdicts can
/// be issued (the bundle has acquisition files) and the regressor loaded.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct SensingRecord {
    /// The bundle has acquisition files.
    pub enabled: bool,
    /// Why sensing is enabled or not.
    pub reason: &'static str,
    /// Viewpoints a sense verdict picks from.
    pub n_viewpoints: usize,
    /// The acquisition regressor (null without one).
    pub acquisition: Option<AcquisitionRecord>,
    /// `probe.enabled`.
    pub probe_enabled: bool,
    /// `decision.tau_u` as resolved.
    pub tau_u: TauURecord,
}

/// The acquisition regressor in the `/ob/config` record.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct AcquisitionRecord {
    /// Its latent dimension.
    pub latent_dim: usize,
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Its config hash.
    pub config_hash: String,
    /// Parameter count.
    pub parameters: usize,
    /// The manifest's SHA-256 of its two files.
    pub sha256: AcquisitionFiles,
}

/// The manifest's SHA-256 entries of the acquisition files (null when absent).
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct AcquisitionFiles {
    /// `acquisition.json`.
    #[serde(rename = "acquisition.json")]
    pub json: Option<serde_json::Value>,
    /// `acquisition.safetensors`.
    #[serde(rename = "acquisition.safetensors")]
    pub safetensors: Option<serde_json::Value>,
}

/// `decision.tau_u` as resolved: its value, where it came from, and the bundle's `sensing.json`.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct TauURecord {
    /// The threshold (null while unresolved).
    pub value: Option<f64>,
    /// `config` (a number in the node config) or `bundle` (the bundle's `sensing.json`).
    #[schemars(extend("enum" = ["config", "bundle"]))]
    pub source: String,
    /// The bundle's `sensing.json` (null without one).
    pub bundle_record: Option<BundleSensingRecord>,
}

/// The bundle's `sensing.json` in the `/ob/config` record.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct BundleSensingRecord {
    /// SHA-256 of `sensing.json`.
    pub sha256: String,
    /// Its content.
    #[schemars(schema_with = "any_object_or_null")]
    pub record: serde_json::Value,
}

impl ConfigRecord {
    /// The record of a resolved config ([`crate::config::NodeConfig::resolve`];
    /// `tau_u_source` is what it returned: `config` or `bundle`).
    pub fn of(bundle: &Bundle, cfg: &NodeConfig, tau_u_source: &str) -> Self {
        let cal = &bundle.calibration;
        Self {
            format: LOG_FORMAT,
            node_version: env!("CARGO_PKG_VERSION"),
            seed: cfg.node.seed,
            config: cfg.clone(),
            bundle: BundleRecord {
                dir: bundle.dir.display().to_string(),
                manifest: bundle.manifest.clone(),
                manifest_sha256: bundle.manifest_sha256.clone(),
                calibration_sha256: bundle.calibration_sha256.clone(),
                calibration: CalibrationRecord {
                    alpha: cal.alpha(),
                    protocol: cal.protocol().as_str(),
                    n: cal.n(),
                    bundle_hash: cal.bundle_hash().map(str::to_string),
                },
                latent_dim: bundle.head.latent_dim(),
                head_parameters: bundle.head.n_parameters(),
            },
            sensing: SensingRecord::of(bundle, cfg, tau_u_source),
            message_types: crate::msg::layout(),
        }
    }
}

impl SensingRecord {
    /// The `sensing` part of the config record.
    pub fn of(bundle: &Bundle, cfg: &NodeConfig, tau_u_source: &str) -> Self {
        let tau_u = TauURecord {
            value: cfg.decision.tau_u.value(),
            source: tau_u_source.to_string(),
            bundle_record: bundle
                .sensing
                .as_ref()
                .map(|s| BundleSensingRecord { sha256: s.sha256.clone(), record: s.record.clone() }),
        };
        match &bundle.acquisition {
            Some(acq) => Self {
                enabled: true,
                reason: "bundle has acquisition.json + acquisition.safetensors",
                n_viewpoints: acq.n_viewpoints(),
                acquisition: Some(AcquisitionRecord {
                    latent_dim: acq.latent_dim(),
                    hidden: acq.spec().hidden.clone(),
                    config_hash: acq.spec().config_hash.clone(),
                    parameters: acq.n_parameters(),
                    sha256: AcquisitionFiles {
                        json: bundle.manifest.pointer("/files/acquisition.json").cloned(),
                        safetensors: bundle.manifest.pointer("/files/acquisition.safetensors").cloned(),
                    },
                }),
                probe_enabled: cfg.probe.enabled,
                tau_u,
            },
            None => Self {
                enabled: false,
                reason: "the bundle has no acquisition files: no sense verdict is issued",
                n_viewpoints: cfg.decision.n_viewpoints as usize,
                acquisition: None,
                probe_enabled: cfg.probe.enabled,
                tau_u,
            },
        }
    }
}

/// The `/ob/config` record of a resolved config as a JSON value (keys sorted:
/// the bytes the log has always had).
pub fn config_record(bundle: &Bundle, cfg: &NodeConfig, tau_u_source: &str) -> serde_json::Value {
    serde_json::to_value(ConfigRecord::of(bundle, cfg, tau_u_source)).unwrap_or(serde_json::Value::Null)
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
        // f64 through conformal::jsonfloat: the three strings, and a finite value's bits.
        let text = serde_json::to_string(&vec![J64(f64::NAN), J64(f64::INFINITY), J64(f64::NEG_INFINITY)]).unwrap();
        assert_eq!(text, r#"["nan","inf","-inf"]"#);
        let back: Vec<J64> = serde_json::from_str(&text).unwrap();
        assert!(back[0].0.is_nan() && back[1].0 == f64::INFINITY && back[2].0 == f64::NEG_INFINITY);
        for x in [0.1, -0.0, 1.0 / 3.0, 5e-324, f64::MAX] {
            let back: J64 = serde_json::from_str(&serde_json::to_string(&J64(x)).unwrap()).unwrap();
            assert_eq!(back.0.to_bits(), x.to_bits(), "{x:e}");
        }
        assert!(serde_json::from_str::<J32>(r#""NaN""#).is_err() && serde_json::from_str::<J64>("null").is_err());
    }

    #[test]
    fn hex_round_trip() {
        let b = [0_u8, 1, 0xab, 0xff];
        assert_eq!(hex(&b), "0001abff");
        assert_eq!(unhex("0001abff").unwrap(), b);
        assert!(unhex("0g").is_none());
    }
}
