//! The JSON Schemas of the log's channels (`ob.log.<Channel>.v1`), derived
//! from the record types that the node serialises (`#[derive(JsonSchema)]` in
//! [`crate::record`], [`crate::config`], [`crate::ipc::DeliveryRecord`] and
//! `conformal::AciStep`), so the schema and the bytes come from one
//! definition. The log writer embeds [`text`] in every log it writes; the
//! files under `crates/decision-node/schemas/` are generated output, checked
//! by the `schema_files_are_current` test and by `decision-node schemas --check`
//! (`make lint`), rewritten by `decision-node schemas --write`.
//!
//! Every schema is JSON Schema 2020-12 describing what the node writes
//! (schemars' serialize contract): a field that is always written is
//! required, `Option` fields are nullable, objects with known properties take
//! no others, and a float that may be non-finite is
//! `{"oneOf": [{"type": "number"}, {"enum": ["nan", "inf", "-inf"]}]}`
//! ([`conformal::jsonfloat`]).

use std::path::Path;
use std::sync::OnceLock;

use schemars::JsonSchema;
use schemars::generate::SchemaSettings;
use serde_json::Value;

use crate::ipc::DeliveryRecord;
use crate::log::{CHANNELS, Channel, N_CHANNELS};
use crate::record::{AciRecord, ConfigRecord, DecisionRecord, FeedbackRecord, LatentRecord, ProbeRecord, RejectRecord};

/// Base of the schemas' `$id`.
pub const ID_BASE: &str = "https://outcome-bottleneck.invalid/schemas/";

/// The schema name of a channel (`ob.log.Latent.v1`).
pub fn name(channel: Channel) -> &'static str {
    CHANNELS[channel as usize].1
}

/// The file a channel's schema is committed as (`ob.log.Latent.v1.json`).
pub fn file_name(channel: Channel) -> String {
    format!("{}.json", name(channel))
}

fn derive<T: JsonSchema>(channel: Channel) -> Value {
    let generator = SchemaSettings::draft2020_12().for_serialize().into_generator();
    let mut schema = generator.into_root_schema_for::<T>().to_value();
    close_objects(&mut schema);
    if let Value::Object(m) = &mut schema {
        m.insert("$id".into(), format!("{ID_BASE}{}", file_name(channel)).into());
        m.insert("title".into(), name(channel).into());
    }
    schema
}

/// Objects with known properties take no others (`additionalProperties: false`
/// unless the schema already says).
fn close_objects(v: &mut Value) {
    match v {
        Value::Object(m) => {
            if m.contains_key("properties") && !m.contains_key("additionalProperties") {
                m.insert("additionalProperties".into(), Value::Bool(false));
            }
            m.values_mut().for_each(close_objects);
        }
        Value::Array(a) => a.iter_mut().for_each(close_objects),
        _ => {}
    }
}

/// The derived schema of a channel.
pub fn schema(channel: Channel) -> Value {
    match channel {
        Channel::Config => derive::<ConfigRecord>(channel),
        Channel::Latent => derive::<LatentRecord>(channel),
        Channel::Decision => derive::<DecisionRecord>(channel),
        Channel::Feedback => derive::<FeedbackRecord>(channel),
        Channel::Aci => derive::<AciRecord>(channel),
        Channel::Reject => derive::<RejectRecord>(channel),
        Channel::Probe => derive::<ProbeRecord>(channel),
        Channel::Delivery => derive::<DeliveryRecord>(channel),
    }
}

/// The schema text of a channel as embedded in the log and committed
/// (pretty-printed, two-space indent, trailing newline). Derived once per process.
pub fn text(channel: Channel) -> &'static str {
    static TEXTS: OnceLock<[String; N_CHANNELS]> = OnceLock::new();
    let texts = TEXTS.get_or_init(|| {
        Channel::ALL.map(|c| {
            let mut t = serde_json::to_string_pretty(&schema(c)).unwrap_or_default();
            t.push('\n');
            t
        })
    });
    &texts[channel as usize]
}

/// Writes every channel's schema file into `dir` (created if missing).
///
/// # Errors
/// The I/O error, naming the file.
pub fn write_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    for c in Channel::ALL {
        let path = dir.join(file_name(c));
        std::fs::write(&path, text(c))
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
    }
    Ok(())
}

/// What differs between the schema files in `dir` and the derived schemas:
/// one line per file that is missing, unreadable or different (with the
/// first differing line), and per `ob.log.*.json` file that no channel
/// derives. Empty when the files are current.
pub fn check_dir(dir: &Path) -> Vec<String> {
    let mut problems = Vec::new();
    for c in Channel::ALL {
        let path = dir.join(file_name(c));
        let derived = text(c);
        match std::fs::read_to_string(&path) {
            Err(e) => problems.push(format!("{}: cannot be read ({e})", path.display())),
            Ok(committed) if committed == derived => {}
            Ok(committed) => {
                let (n, a, b) = committed
                    .lines()
                    .map(Some)
                    .chain(std::iter::repeat(None))
                    .zip(derived.lines().map(Some).chain(std::iter::repeat(None)))
                    .take(committed.lines().count().max(derived.lines().count()) + 1)
                    .enumerate()
                    .find(|(_, (a, b))| a != b)
                    .map_or((0, None, None), |(i, (a, b))| (i + 1, a, b));
                let show =
                    |l: Option<&str>| l.map_or_else(|| "(end of file)".to_string(), |l| format!("`{}`", l.trim()));
                problems.push(format!(
                    "{} differs from the schema derived from the record type (line {n}: file {}, derived {})",
                    path.display(),
                    show(a),
                    show(b)
                ));
            }
        }
    }
    if let Ok(entries) = std::fs::read_dir(dir) {
        let known: Vec<String> = Channel::ALL.iter().map(|&c| file_name(c)).collect();
        let mut stale: Vec<String> = entries
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|f| f.starts_with("ob.log.") && f.ends_with(".json") && !known.contains(f))
            .collect();
        stale.sort();
        for f in stale {
            problems.push(format!("{}: no log channel has this schema", dir.join(f).display()));
        }
    }
    problems
}

/// The hint printed with drift.
pub const REWRITE_HINT: &str = "run `cargo run -p decision-node -- schemas --write crates/decision-node/schemas` (or OB_WRITE_SCHEMAS=1 cargo test -p decision-node schema_files_are_current)";

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn committed_dir() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas")
    }

    /// The committed `schemas/ob.log.*.v1.json` are the derived ones;
    /// `OB_WRITE_SCHEMAS=1` rewrites them.
    #[test]
    fn schema_files_are_current() {
        let dir = committed_dir();
        if std::env::var_os("OB_WRITE_SCHEMAS").is_some() {
            write_dir(&dir).unwrap();
        }
        let problems = check_dir(&dir);
        assert!(problems.is_empty(), "{}\n{REWRITE_HINT}", problems.join("\n"));
    }

    /// A copy of the committed folder with one property dropped from one
    /// file fails the check, naming that file (and only that file).
    #[test]
    fn check_names_the_drifted_file() {
        let tmp = tempfile::tempdir().unwrap();
        write_dir(tmp.path()).unwrap();
        assert!(check_dir(tmp.path()).is_empty());
        let path = tmp.path().join("ob.log.Feedback.v1.json");
        let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        v["properties"].as_object_mut().unwrap().remove("slip").unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap() + "\n").unwrap();
        let problems = check_dir(tmp.path());
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].contains("ob.log.Feedback.v1.json") && problems[0].contains("differs"), "{problems:?}");
        // A missing file and a stale one are named too.
        std::fs::remove_file(tmp.path().join("ob.log.Aci.v1.json")).unwrap();
        std::fs::write(tmp.path().join("ob.log.Old.v1.json"), "{}").unwrap();
        let problems = check_dir(tmp.path()).join("\n");
        assert!(problems.contains("ob.log.Aci.v1.json: cannot be read"), "{problems}");
        assert!(problems.contains("ob.log.Old.v1.json: no log channel"), "{problems}");
    }

    /// A log the writer makes carries, per channel, the derived schema: the
    /// committed file's bytes.
    #[test]
    fn the_log_embeds_the_committed_schemas() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("t.mcap");
        let mut w = crate::log::LogWriter::create(&path, 4).unwrap();
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        assert_eq!(summary.channels.len(), N_CHANNELS);
        for ch in summary.channels.values() {
            let c = Channel::from_topic(&ch.topic).unwrap();
            let s = ch.schema.as_ref().unwrap();
            assert_eq!((s.name.as_str(), s.encoding.as_str()), (name(c), "jsonschema"));
            let committed = std::fs::read(committed_dir().join(file_name(c))).unwrap();
            assert!(
                s.data.as_ref() == committed.as_slice(),
                "{}: the log's schema is not the committed file",
                ch.topic
            );
        }
    }

    /// A corrupted schema record in the log's header (which no chunk CRC
    /// covers) is reported by the reader (the data-section CRC).
    #[test]
    fn a_corrupted_embedded_schema_is_reported() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("t.mcap");
        let mut w = crate::log::LogWriter::create(&path, 4).unwrap();
        w.write(Channel::Latent, &serde_json::json!({"seq": 1})).unwrap();
        w.finish().unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        assert!(crate::log::read_log(&path).unwrap().truncated.is_none());
        let at = bytes.windows(7).position(|w| w == b"\"title\"").unwrap();
        bytes[at + 1] = b'T';
        std::fs::write(&path, &bytes).unwrap();
        let log = crate::log::read_log(&path).unwrap();
        let note = log.truncated.expect("the corruption is reported");
        assert!(note.to_lowercase().contains("crc"), "{note}");
    }

    /// The schemas describe non-finite floats by the convention, and the
    /// records the node writes validate structurally where it matters.
    #[test]
    fn non_finite_floats_are_described() {
        let decision = schema(Channel::Decision);
        let s = &decision["properties"]["s"];
        assert_eq!(s["oneOf"][1]["enum"], serde_json::json!(["nan", "inf", "-inf"]), "{s}");
        assert_eq!(decision["properties"]["cand_s"]["items"]["oneOf"][0]["type"], "number");
        let aci = schema(Channel::Aci);
        let step = aci["$defs"]["AciStep"]["properties"]["q_hat"].clone();
        assert_eq!(step["oneOf"][1]["enum"], serde_json::json!(["nan", "inf", "-inf"]), "{aci}");
        let config = schema(Channel::Config);
        let tr = &config["$defs"]["ProbeSection"]["properties"]["trust_radius"];
        assert_eq!(tr["oneOf"][1]["enum"], serde_json::json!(["nan", "inf", "-inf"]), "{config}");
        for c in Channel::ALL {
            let v = schema(c);
            assert_eq!(v["title"], name(c));
            assert_eq!(v["$schema"], "https://json-schema.org/draft/2020-12/schema");
            assert!(v["required"].as_array().is_some_and(|r| !r.is_empty()), "{c:?}");
        }
    }
}
