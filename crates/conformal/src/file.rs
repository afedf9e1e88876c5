//! `calibration.json` (docs/conformal.md, "`calibration.json`").
//!
//! ```json
//! {
//!   "alpha": 0.1,
//!   "protocol": "one-per-scene",
//!   "descriptive": false,
//!   "n": 1000,
//!   "scores": [0.0123, 0.0456, ...],
//!   "bundle_hash": "sha256:..." ,
//!   "seed": 42
//! }
//! ```
//!
//! `alpha`, `protocol`, `n` and `scores` (sorted ascending, `n` of them) are
//! required. `protocol` is `one-per-scene`, `all-pairs` (descriptive only) or
//! `selected-action`. Scores are JSON numbers in shortest round-trip form; a
//! selected-action score of `-inf` (a scene with no failing candidate) is
//! the string `"-inf"`. `bundle_hash` is a string or `null`, `seed` an
//! unsigned integer or `null`; both may be absent. `descriptive`, when present,
//! must agree with the protocol. Other keys are ignored. A reader refuses a
//! file whose `n` is too small for its `alpha`.

use std::path::Path;

use serde_json::{Map, Value};

use crate::error::{Error, Result};
use crate::jsonfloat;
use crate::rank::conformal_rank;
use crate::split::{Calibration, Protocol};

impl Calibration {
    /// The `calibration.json` text (pretty-printed, trailing newline).
    pub fn to_json_string(&self) -> String {
        let mut m = Map::new();
        m.insert("alpha".into(), jsonfloat::to_value(self.alpha));
        m.insert("protocol".into(), Value::String(self.protocol.as_str().into()));
        m.insert("descriptive".into(), Value::Bool(self.is_descriptive()));
        m.insert("n".into(), Value::from(self.scores.len()));
        m.insert("scores".into(), Value::Array(self.scores.iter().map(|&x| jsonfloat::to_value(x)).collect()));
        m.insert("bundle_hash".into(), self.bundle_hash.clone().map_or(Value::Null, Value::String));
        m.insert("seed".into(), self.seed.map_or(Value::Null, Value::from));
        let mut text = Value::Object(m).to_string();
        text.push('\n');
        text
    }

    /// Writes `calibration.json` to `path`.
    ///
    /// # Errors
    /// [`Error::CalibrationIo`] naming the file.
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        std::fs::write(path, self.to_json_string())
            .map_err(|source| Error::CalibrationIo { path: path.to_path_buf(), source })
    }

    /// Reads `calibration.json` from `path`.
    ///
    /// # Errors
    /// [`Error::CalibrationIo`], [`Error::CalibrationJson`], or
    /// [`Error::CalibrationField`] naming the file and the field.
    pub fn read_json(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| Error::CalibrationIo { path: path.to_path_buf(), source })?;
        Self::from_json_str(&text, path)
    }

    /// Parses `calibration.json` text; `path` only names the file in errors.
    ///
    /// # Errors
    /// [`Error::CalibrationJson`] or [`Error::CalibrationField`].
    pub fn from_json_str(text: &str, path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let field_err = |field: &str, reason: String| Error::CalibrationField {
            path: path.to_path_buf(),
            field: field.to_string(),
            reason,
        };
        let root: Value =
            serde_json::from_str(text).map_err(|source| Error::CalibrationJson { path: path.to_path_buf(), source })?;
        let obj = root.as_object().ok_or_else(|| field_err("(root)", "not a JSON object".into()))?;
        let get = |field: &str| obj.get(field).ok_or_else(|| field_err(field, "missing".into()));

        let alpha = get("alpha")?.as_f64().ok_or_else(|| field_err("alpha", "not a number".into()))?;
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(field_err("alpha", format!("{alpha} is not inside (0, 1)")));
        }

        let protocol_v = get("protocol")?;
        let protocol = protocol_v.as_str().and_then(Protocol::parse).ok_or_else(|| {
            field_err(
                "protocol",
                format!("{protocol_v} is not one of \"one-per-scene\", \"all-pairs\", \"selected-action\""),
            )
        })?;

        if let Some(d) = obj.get("descriptive") {
            match d.as_bool() {
                Some(d) if d == protocol.is_descriptive() => {}
                Some(d) => {
                    return Err(field_err("descriptive", format!("{d} contradicts protocol {protocol}")));
                }
                None => return Err(field_err("descriptive", "not a boolean".into())),
            }
        }

        let n = get("n")?.as_u64().ok_or_else(|| field_err("n", "not an unsigned integer".into()))?;

        let raw = get("scores")?.as_array().ok_or_else(|| field_err("scores", "not an array".into()))?;
        if raw.len() as u64 != n {
            return Err(field_err("scores", format!("has {} entries but n = {n}", raw.len())));
        }
        if raw.is_empty() {
            return Err(field_err("n", "the calibration set is empty".into()));
        }
        let mut scores = Vec::with_capacity(raw.len());
        for (i, v) in raw.iter().enumerate() {
            let field = || format!("scores[{i}]");
            let x = jsonfloat::from_value(v).ok_or_else(|| field_err(&field(), format!("{v} is not a number")))?;
            let admissible = x.is_finite() || (protocol == Protocol::SelectedAction && x == f64::NEG_INFINITY);
            if !admissible {
                return Err(field_err(&field(), format!("{x} is not admissible for protocol {protocol}")));
            }
            if let Some(&prev) = scores.last()
                && x < prev
            {
                return Err(field_err(&field(), format!("{x} < {prev}: scores are not sorted ascending")));
            }
            scores.push(x);
        }

        let bundle_hash = match obj.get("bundle_hash") {
            None | Some(Value::Null) => None,
            Some(Value::String(s)) => Some(s.clone()),
            Some(v) => return Err(field_err("bundle_hash", format!("{v} is not a string"))),
        };
        let seed = match obj.get("seed") {
            None | Some(Value::Null) => None,
            Some(v) => Some(v.as_u64().ok_or_else(|| field_err("seed", format!("{v} is not an unsigned integer")))?),
        };

        let rank = conformal_rank(scores.len(), alpha).map_err(|e| field_err("n", e.to_string()))?;
        Ok(Self { alpha, protocol, scores, rank, seed, bundle_hash })
    }
}
