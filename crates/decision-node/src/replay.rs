//! `decision-node replay` and `decision-node inspect`.
//!
//! Replay rebuilds the engine from the `/ob/config` record and the bundle,
//! feeds the logged inputs (`/ob/latent`, `/ob/feedback`) in file order
//! through the serving loop's own [`Session`] (its entries kept in memory
//! instead of going to the logger thread, and serialised by the logger's
//! [`Entry::records`]), and compares every output record (`/ob/decision`,
//! `/ob/aci`, `/ob/reject`, `/ob/probe`) with the logged one, field by field
//! (as JSON text, so every float compares bit for bit, -0 included), after
//! dropping the run-varying `timing` key. Decision payloads are compared as
//! their 96 bytes; the persisted latents (`/ob/probe`) and the latent each
//! decision used (`latent_used`) are compared like every other field.
//! `/ob/delivery` records (which subscribers received a message) depend on
//! the run and are not compared.
//! Each decision is scored on `threads` threads; the result does not depend on it.

use serde_json::Value;

use crate::bundle::Bundle;
use crate::config::NodeConfig;
use crate::decide::Engine;
use crate::error::{Error, Result};
use crate::log::{
    LogContents, LoggedMessage, TOPIC_ACI, TOPIC_CONFIG, TOPIC_DECISION, TOPIC_DELIVERY, TOPIC_FEEDBACK, TOPIC_LATENT,
    TOPIC_PROBE, TOPIC_REJECT,
};
use crate::logger::Entry;
use crate::msg::decision_from_bytes;
use crate::record::{FeedbackRecord, LatentRecord, unhex};
use crate::session::{Input, Session};

/// The first output that differs.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// Index of the logged message (file order), if there is one.
    pub index: Option<usize>,
    /// Channel.
    pub topic: String,
    /// Sequence number of the decision concerned.
    pub seq: Option<u64>,
    /// Differing fields, `name: logged X, replayed Y`.
    pub fields: Vec<String>,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "first divergence at ")?;
        match self.index {
            Some(i) => write!(f, "log message {i}")?,
            None => write!(f, "the end of the log")?,
        }
        write!(f, " on {}", self.topic)?;
        if let Some(seq) = self.seq {
            write!(f, " (seq {seq})")?;
        }
        for field in &self.fields {
            write!(f, "\n  {field}")?;
        }
        Ok(())
    }
}

/// The outcome of a replay.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    /// Inputs fed (latents + feedback).
    pub inputs: usize,
    /// Output records compared.
    pub compared: usize,
    /// The first difference, if any.
    pub divergence: Option<Divergence>,
    /// The log's truncation note, if any.
    pub truncated: Option<String>,
}

fn record_err(log: &LogContents, m: &LoggedMessage, reason: String) -> Error {
    Error::LogRecord { file: log.path.clone(), index: m.index, topic: m.topic.clone(), reason }
}

/// The node config logged in `/ob/config`.
///
/// # Errors
/// [`Error::LogRecord`] when the first message is not a valid config record,
/// [`Error::ConfigField`] (naming the log and the key) when a value is out of range.
pub fn logged_config(log: &LogContents) -> Result<(NodeConfig, Value)> {
    let Some(first) = log.messages.first() else {
        return Err(Error::LogRecord {
            file: log.path.clone(),
            index: 0,
            topic: TOPIC_CONFIG.into(),
            reason: "the log holds no message".into(),
        });
    };
    if first.topic != TOPIC_CONFIG {
        return Err(record_err(log, first, "the first message must be the /ob/config record".into()));
    }
    let cfg_value = first.json.get("config").cloned().unwrap_or(Value::Null);
    let cfg: NodeConfig =
        serde_json::from_value(cfg_value).map_err(|e| record_err(log, first, format!("field `config`: {e}")))?;
    // The node only ever logs a validated config; a log whose config is out
    // of range is corrupted (or not the node's) and is refused, naming the key.
    cfg.validate(&log.path)?;
    Ok((cfg, first.json.clone()))
}

fn strip(mut v: Value) -> Value {
    if let Value::Object(m) = &mut v {
        m.remove("timing");
    }
    v
}

fn describe(v: Option<&Value>) -> String {
    v.map_or_else(|| "(absent)".into(), |v| v.to_string())
}

fn diff(logged: &Value, replayed: &Value) -> Vec<String> {
    let mut out = Vec::new();
    if let (Some(a), Some(b)) =
        (logged.get("payload").and_then(Value::as_str), replayed.get("payload").and_then(Value::as_str))
        && a != b
    {
        let da = unhex(a).and_then(|b| decision_from_bytes(&b));
        let db = unhex(b).and_then(|b| decision_from_bytes(&b));
        if let (Some(da), Some(db)) = (da, db) {
            let fa = format!("{da:?}");
            let fb = format!("{db:?}");
            out.push(format!("payload (DecisionMsg bytes): logged {fa}, replayed {fb}"));
        } else {
            out.push(format!("payload: logged {a}, replayed {b}"));
        }
    }
    match (logged, replayed) {
        (Value::Object(a), Value::Object(b)) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                if k == "payload" {
                    continue;
                }
                if a.get(k).map(Value::to_string) != b.get(k).map(Value::to_string) {
                    out.push(format!("{k}: logged {}, replayed {}", describe(a.get(k)), describe(b.get(k))));
                }
            }
        }
        _ if logged != replayed => out.push(format!("logged {logged}, replayed {replayed}")),
        _ => {}
    }
    out
}

/// Replays a read log against a bundle.
///
/// # Errors
/// [`Error::LogRecord`] for a missing or malformed config or input record,
/// [`Error::BundleField`] when the bundle differs from the logged one.
pub fn replay(log: &LogContents, bundle: &Bundle, threads: usize) -> Result<ReplayReport> {
    let (cfg, config_json) = logged_config(log)?;
    let logged_hash = config_json.pointer("/bundle/manifest_sha256").and_then(Value::as_str).unwrap_or("");
    if logged_hash != bundle.manifest_sha256 {
        return Err(Error::BundleField {
            file: bundle.dir.join("manifest.json"),
            field: "sha256".into(),
            reason: format!(
                "the log was written with bundle manifest {logged_hash}, this bundle's is {}",
                bundle.manifest_sha256
            ),
        });
    }
    let logged_cal = config_json.pointer("/bundle/calibration_sha256").and_then(Value::as_str).unwrap_or("");
    if logged_cal != bundle.calibration_sha256 {
        return Err(Error::BundleField {
            file: bundle.dir.join("calibration.json"),
            field: "sha256".into(),
            reason: format!("the log used calibration {logged_cal}, this one is {}", bundle.calibration_sha256),
        });
    }
    let mut cfg = cfg;
    cfg.node.threads = threads.clamp(1, 64);
    // A head conditioned on the gripper decides for the logged descriptor (no gripper file needed);
    // only then is the bundle copied to give its head that gripper.
    let with_gripper;
    let bundle = if bundle.head.spec().gripper.is_some() || cfg.node.gripper_descriptor.is_some() {
        let mut b = bundle.clone();
        b.apply_gripper(&mut cfg, std::path::Path::new("(the log's /ob/config)"))?;
        with_gripper = b;
        &with_gripper
    } else {
        bundle
    };
    // The serving loop's own code: a session whose entries are kept, not logged.
    let mut session = Session::collecting(Engine::new(bundle, cfg)?);
    let mut no_publish = |_m: crate::msg::DecisionMsg| -> Result<()> { Ok(()) };

    // Feed the inputs in file order; collect the expected outputs.
    let mut inputs = 0;
    let mut expected: Vec<&LoggedMessage> = Vec::new();
    for m in &log.messages[1..] {
        match m.topic.as_str() {
            TOPIC_LATENT => {
                let r: LatentRecord =
                    serde_json::from_value(m.json.clone()).map_err(|e| record_err(log, m, e.to_string()))?;
                session.input(&Input::Latent(r.to_msg(), r.timing.recv_ns), &mut no_publish)?;
                inputs += 1;
            }
            TOPIC_FEEDBACK => {
                let r: FeedbackRecord =
                    serde_json::from_value(m.json.clone()).map_err(|e| record_err(log, m, e.to_string()))?;
                session.input(&Input::Feedback(r.to_msg(), r.timing.recv_ns), &mut no_publish)?;
                inputs += 1;
            }
            TOPIC_DECISION | TOPIC_ACI | TOPIC_REJECT | TOPIC_PROBE => expected.push(m),
            // Transport records (what subscribers received) depend on the run, not the inputs.
            TOPIC_DELIVERY => {}
            TOPIC_CONFIG => return Err(record_err(log, m, "a second /ob/config record".into())),
            other => return Err(record_err(log, m, format!("unknown channel {other}"))),
        }
    }

    // The outputs, in the order the logger writes them (`Entry::records`).
    let mut produced: Vec<(&'static str, Value, Option<u64>)> = Vec::new();
    let mut buf = Vec::new();
    for entry in session.take_entries() {
        let seq = match &entry {
            Entry::Latent { input, .. } => Some(input.seq),
            Entry::Feedback { input, .. } => Some(input.decision_seq),
            Entry::Record(..) => None,
        };
        entry.records(&mut buf, &mut |channel, data| {
            let topic = channel.topic();
            if matches!(topic, TOPIC_DECISION | TOPIC_ACI | TOPIC_REJECT | TOPIC_PROBE) {
                let v: Value = serde_json::from_slice(data)
                    .map_err(|e| Error::Mcap { file: log.path.clone(), message: format!("replayed {topic}: {e}") })?;
                produced.push((topic, strip(v), seq));
            }
            Ok(())
        })?;
    }

    let mut divergence = None;
    let mut compared = 0;
    for (i, (topic, value, seq)) in produced.iter().enumerate() {
        let Some(logged) = expected.get(i) else {
            if log.truncated.is_none() {
                divergence = Some(Divergence {
                    index: None,
                    topic: (*topic).into(),
                    seq: *seq,
                    fields: vec!["replay produced an output the log does not have".into()],
                });
            }
            break;
        };
        compared += 1;
        let logged_value = strip(logged.json.clone());
        let fields = if logged.topic != *topic {
            vec![format!("channel: logged {}, replayed {topic}", logged.topic)]
        } else {
            diff(&logged_value, value)
        };
        if !fields.is_empty() {
            divergence = Some(Divergence { index: Some(logged.index), topic: logged.topic.clone(), seq: *seq, fields });
            break;
        }
    }
    if divergence.is_none()
        && let Some(extra) = expected.get(produced.len())
    {
        divergence = Some(Divergence {
            index: Some(extra.index),
            topic: extra.topic.clone(),
            seq: None,
            fields: vec!["the log has an output that replay did not produce".into()],
        });
    }
    Ok(ReplayReport { inputs, compared, divergence, truncated: log.truncated.clone() })
}

fn percentile(sorted: &[u64], p: f64) -> Option<u64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// Nearest-rank percentiles (p50, p90, p99, max) of nanosecond values, in microseconds.
pub fn latency_summary(values_ns: &[u64]) -> Value {
    let mut v = values_ns.to_vec();
    v.sort_unstable();
    let us = |x: Option<u64>| x.map_or(Value::Null, |x| Value::from(x as f64 / 1000.0));
    serde_json::json!({
        "n": v.len(),
        "p50_us": us(percentile(&v, 50.0)),
        "p90_us": us(percentile(&v, 90.0)),
        "p99_us": us(percentile(&v, 99.0)),
        "max_us": us(v.last().copied()),
    })
}

/// The `inspect` summary of a read log.
pub fn inspect(log: &LogContents) -> Value {
    let mut verdicts = [0_u64; 4];
    let mut rejects = std::collections::BTreeMap::<String, u64>::new();
    let mut latency = Vec::new();
    let (mut n_latent, mut n_feedback, mut n_aci, mut n_err, mut n_success) = (0_u64, 0_u64, 0_u64, 0_u64, 0_u64);
    let (mut n_probe, mut n_reassimilated, mut n_persisted_used) = (0_u64, 0_u64, 0_u64);
    let mut alpha_last = None;
    let (mut undelivered, mut undelivered_msgs) = (0_u64, 0_u64);
    let mut delivery_totals = Value::Null;
    for m in &log.messages {
        match m.topic.as_str() {
            TOPIC_DELIVERY => match m.json.get("kind").and_then(Value::as_str) {
                Some("undelivered") => {
                    undelivered_msgs += 1;
                    undelivered += m.json.get("undelivered").and_then(Value::as_u64).unwrap_or(0);
                }
                Some("totals") => delivery_totals = m.json.clone(),
                _ => {}
            },
            TOPIC_LATENT => n_latent += 1,
            TOPIC_FEEDBACK => n_feedback += 1,
            TOPIC_DECISION => {
                if let Some(v) = m.json.get("verdict").and_then(Value::as_u64).filter(|&v| v < 4) {
                    verdicts[v as usize] += 1;
                }
                if let Some(l) = m.json.pointer("/timing/latency_ns").and_then(Value::as_u64) {
                    latency.push(l);
                }
                let source = m.json.pointer("/latent_used/source").and_then(Value::as_str);
                n_persisted_used += u64::from(source.is_some_and(|s| s != "message"));
            }
            TOPIC_PROBE => match m.json.get("kind").and_then(Value::as_str) {
                Some("reassimilated") => n_reassimilated += 1,
                _ => n_probe += 1,
            },
            TOPIC_ACI => {
                n_aci += 1;
                n_err += u64::from(m.json.get("err").and_then(Value::as_bool).unwrap_or(false));
                n_success += m.json.get("success").and_then(Value::as_u64).unwrap_or(0);
                alpha_last = m.json.get("alpha_next").cloned();
            }
            TOPIC_REJECT => {
                let name = m.json.get("name").and_then(Value::as_str).unwrap_or("?").to_string();
                let kind = m.json.get("kind").and_then(Value::as_str).unwrap_or("?");
                *rejects.entry(format!("{kind}:{name}")).or_insert(0) += 1;
            }
            _ => {}
        }
    }
    let decided: u64 = verdicts.iter().sum();
    let rate = |x: u64, n: u64| if n == 0 { Value::Null } else { Value::from(x as f64 / n as f64) };
    let config = log.messages.first().filter(|m| m.topic == TOPIC_CONFIG).map(|m| &m.json);
    serde_json::json!({
        "file": log.path.display().to_string(),
        "complete": log.truncated.is_none(),
        "truncated": log.truncated,
        "messages": log.messages.len(),
        "prefix": config.and_then(|c| c.pointer("/config/node/prefix")).cloned(),
        "seed": config.and_then(|c| c.get("seed")).cloned(),
        "k": config.and_then(|c| c.pointer("/config/decision/k")).cloned(),
        "bundle_manifest_sha256": config.and_then(|c| c.pointer("/bundle/manifest_sha256")).cloned(),
        "latents": n_latent,
        "decisions": decided,
        "verdicts": {"act": verdicts[0], "abstain": verdicts[1], "sense": verdicts[2], "rejected": verdicts[3]},
        "act_rate": rate(verdicts[0], decided),
        "abstention_rate": rate(verdicts[1], decided),
        "feedback": n_feedback,
        "feedback_applied": n_aci,
        "empirical_coverage": rate(n_aci.saturating_sub(n_err), n_aci),
        "success_rate_when_acting": rate(n_success, n_aci),
        "alpha_t_last": alpha_last,
        "sensing_enabled": config.and_then(|c| c.pointer("/sensing/enabled")).cloned(),
        "probe_updates": n_probe,
        "reassimilations": n_reassimilated,
        "decisions_on_persisted_latents": n_persisted_used,
        "rejects": rejects,
        "delivery": {
            "undelivered": undelivered,
            "undelivered_messages": undelivered_msgs,
            "totals": delivery_totals,
        },
        "latency_recv_to_publish": latency_summary(&latency),
    })
}
