//! Reading a bundle's head: `head.json`, `head.safetensors`, `manifest.json`.
//!
//! Validation order: the manifest hashes of both head files first (a file
//! that changed since export is refused before it is parsed), then the
//! schema version and fields of `head.json`, then every tensor's presence,
//! dtype, shape and finiteness. Tensors the layout does not name are refused
//! too, so a bundle from a different layout cannot load by accident.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};
use crate::features::ActionFeatures;

/// The `head.json` schema version this build reads and writes.
pub const SCHEMA_VERSION: u64 = 1;
/// File name of the head's weights inside a bundle.
pub const HEAD_WEIGHTS: &str = "head.safetensors";
/// File name of the head's description inside a bundle.
pub const HEAD_JSON: &str = "head.json";
/// File name of the bundle manifest.
pub const MANIFEST: &str = "manifest.json";
/// Number of head outputs per (z, a) pair.
pub const N_OUTPUTS: usize = 6;
/// The head outputs, in storage order (docs/ARCHITECTURE.md, "The outcome head"; paper Eq. headfactor).
pub const OUTPUT_NAMES: [&str; N_OUTPUTS] =
    ["success_logit", "margin_mean", "margin_log_std", "slip_zero_logit", "slip_log_mean", "slip_log_std"];

/// The content of `head.json`: the layout of the outcome head.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadSpec {
    /// Version of this schema; must equal [`SCHEMA_VERSION`].
    pub schema_version: u64,
    /// Latent dimension d.
    pub latent_dim: usize,
    /// Action dimension (7: translation, axis-angle, width; Eq. action).
    pub action_dim: usize,
    /// Default layer width the lists below were built from.
    pub hidden: usize,
    /// Output widths of the action MLP layers, each followed by the
    /// activation; the last one is the embedding width that FiLM modulates.
    pub action_layers: Vec<usize>,
    /// Output widths of the trunk layers, each followed by the activation.
    pub trunk_layers: Vec<usize>,
    /// Activation function; only `"silu"` is defined.
    pub activation: String,
    /// The action chart (see [`crate::features`]): `"axis_angle"` (7
    /// features, the raw action) or `"rot6d"` (10 features: translation, the
    /// first and third columns of the rotation matrix, width). A `head.json`
    /// without the field is `"axis_angle"`.
    #[serde(default = "default_action_features")]
    pub action_features: String,
    /// Mean subtracted from each action feature before the action MLP (one
    /// value per feature of the chart).
    pub action_mean: Vec<f32>,
    /// Standard deviation dividing each centred action feature.
    pub action_std: Vec<f32>,
    /// Output names in order; must equal [`OUTPUT_NAMES`].
    pub outputs: Vec<String>,
    /// Hash of the training configuration that produced the head.
    pub config_hash: String,
    /// The gripper descriptor g the head is conditioned on (issue 19; docs/ARCHITECTURE.md, "The
    /// outcome head"), or `None`: a head of one gripper, the one it was trained on (every
    /// `head.json` written before the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper: Option<GripperSpec>,
}

/// The `gripper` block of `head.json`: the descriptor's components, the family's ranges (a g
/// outside them is refused) and the normalisation the action MLP's gripper inputs were trained with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperSpec {
    /// Component names in input order (the wrench crate's `gripper::DESCRIPTOR`).
    pub names: Vec<String>,
    /// Smallest value of each component over the family.
    pub min: Vec<f32>,
    /// Largest value of each component over the family.
    pub max: Vec<f32>,
    /// Mean subtracted from each component before the action MLP.
    pub mean: Vec<f32>,
    /// Standard deviation dividing each centred component (positive).
    pub std: Vec<f32>,
}

impl GripperSpec {
    /// Number of components G.
    pub fn dim(&self) -> usize {
        self.names.len()
    }

    fn validate(&self, file: &Path) -> Result<()> {
        let bad = |field: &str, message: String| Error::InvalidField {
            file: file.to_path_buf(),
            field: format!("gripper.{field}"),
            message,
        };
        if self.names.is_empty() || self.names.iter().any(String::is_empty) {
            return Err(bad("names", format!("must be a non-empty list of names, found {:?}", self.names)));
        }
        for (i, n) in self.names.iter().enumerate() {
            if self.names[..i].contains(n) {
                return Err(bad("names", format!("{n:?} is listed twice")));
            }
        }
        for (field, v) in [("min", &self.min), ("max", &self.max), ("mean", &self.mean), ("std", &self.std)] {
            if v.len() != self.dim() {
                return Err(bad(field, format!("needs {} values (one per name), found {}", self.dim(), v.len())));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(bad(field, format!("value {i} ({}) is not finite", self.names[i])));
            }
        }
        if let Some(i) = self.std.iter().position(|&x| x <= 0.0) {
            return Err(bad("std", format!("value {i} ({}) is not positive", self.names[i])));
        }
        if let Some(i) = (0..self.dim()).find(|&i| self.min[i] > self.max[i]) {
            return Err(bad("min", format!("{} above gripper.max ({} > {})", self.names[i], self.min[i], self.max[i])));
        }
        Ok(())
    }

    /// `g` normalised for the action MLP, after checking its length, finiteness and that every
    /// component lies in the family's range (the error names the component).
    pub fn normalise(&self, g: &[f32]) -> Result<Vec<f32>> {
        if g.len() != self.dim() {
            return Err(Error::InputShape {
                name: "gripper",
                expected: format!("{} values ({})", self.dim(), self.names.join(", ")),
                found: format!("{} values", g.len()),
            });
        }
        for (i, &x) in g.iter().enumerate() {
            if !x.is_finite() || x < self.min[i] || x > self.max[i] {
                return Err(Error::GripperOutOfRange {
                    field: self.names[i].clone(),
                    value: x,
                    min: self.min[i],
                    max: self.max[i],
                });
            }
        }
        Ok(g.iter().enumerate().map(|(i, &x)| (x - self.mean[i]) / self.std[i]).collect())
    }
}

fn default_action_features() -> String {
    ActionFeatures::AxisAngle.name().to_string()
}

impl HeadSpec {
    /// The action chart named by `action_features`, or
    /// [`Error::InvalidField`] naming `file` and the field.
    pub fn features(&self, file: &Path) -> Result<ActionFeatures> {
        ActionFeatures::from_name(file, &self.action_features)
    }

    /// Width of the action MLP's input: the number of features of the chart
    /// (the raw action dimension for an unknown chart, which
    /// [`HeadSpec::validate`] refuses).
    pub fn feature_dim(&self) -> usize {
        ActionFeatures::parse(&self.action_features).map_or(self.action_dim, ActionFeatures::dim)
    }

    /// Gripper descriptor components G the head reads (0 for a head of one gripper).
    pub fn gripper_dim(&self) -> usize {
        self.gripper.as_ref().map_or(0, GripperSpec::dim)
    }

    /// Width of the first action layer's input: the chart's features, then the gripper's.
    pub fn input_dim(&self) -> usize {
        self.feature_dim() + self.gripper_dim()
    }

    /// Checks every field for values the head cannot use.
    pub fn validate(&self, file: &Path) -> Result<()> {
        let bad = |field: &str, message: String| Error::InvalidField {
            file: file.to_path_buf(),
            field: field.to_string(),
            message,
        };
        if self.schema_version != SCHEMA_VERSION {
            return Err(Error::SchemaVersion {
                file: file.to_path_buf(),
                found: self.schema_version,
                supported: SCHEMA_VERSION,
            });
        }
        if self.latent_dim == 0 {
            return Err(bad("latent_dim", "must be positive".into()));
        }
        if self.action_dim != 7 {
            return Err(bad("action_dim", format!("must be 7 (Eq. action), found {}", self.action_dim)));
        }
        for (field, list) in [("action_layers", &self.action_layers), ("trunk_layers", &self.trunk_layers)] {
            if list.is_empty() || list.contains(&0) {
                return Err(bad(field, format!("must be a non-empty list of positive widths, found {list:?}")));
            }
        }
        if self.activation != "silu" {
            return Err(bad("activation", format!("only \"silu\" is defined, found {:?}", self.activation)));
        }
        let features = self.features(file)?;
        for (field, v) in [("action_mean", &self.action_mean), ("action_std", &self.action_std)] {
            if v.len() != features.dim() {
                return Err(bad(
                    field,
                    format!(
                        "needs {} values (one per {:?} action feature), found {}",
                        features.dim(),
                        features.name(),
                        v.len()
                    ),
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(bad(field, format!("value {i} is not finite")));
            }
        }
        if let Some(i) = self.action_std.iter().position(|&x| x <= 0.0) {
            return Err(bad("action_std", format!("value {i} is not positive")));
        }
        if self.outputs.iter().map(String::as_str).ne(OUTPUT_NAMES) {
            return Err(bad("outputs", format!("must be {OUTPUT_NAMES:?}, found {:?}", self.outputs)));
        }
        if let Some(g) = &self.gripper {
            g.validate(file)?;
        }
        Ok(())
    }

    /// The tensors the layout needs, as (name, shape) in a fixed order.
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut v = Vec::new();
        let mut n_in = self.input_dim();
        for (i, &w) in self.action_layers.iter().enumerate() {
            v.push((format!("action.{i}.weight"), vec![w, n_in]));
            v.push((format!("action.{i}.bias"), vec![w]));
            n_in = w;
        }
        let emb = n_in;
        for part in ["gamma", "beta"] {
            v.push((format!("film.{part}.weight"), vec![emb, self.latent_dim]));
            v.push((format!("film.{part}.bias"), vec![emb]));
        }
        for (i, &w) in self.trunk_layers.iter().enumerate() {
            v.push((format!("trunk.{i}.weight"), vec![w, n_in]));
            v.push((format!("trunk.{i}.bias"), vec![w]));
            n_in = w;
        }
        v.push(("out.weight".into(), vec![N_OUTPUTS, n_in]));
        v.push(("out.bias".into(), vec![N_OUTPUTS]));
        v
    }
}

/// The content of `manifest.json` (docs/training.md, "Bundle").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// sha256 (lower-case hex) of every file of the bundle, by file name.
    pub files: BTreeMap<String, String>,
    /// Hash of the dataset manifest the bundle was trained on, if any.
    #[serde(default)]
    pub dataset_manifest_hash: Option<String>,
    /// Git commit of the code that exported the bundle, if known.
    #[serde(default)]
    pub git_commit: Option<String>,
}

/// Lower-case hex sha256 of a byte string.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>> {
    fs::read(path).map_err(|source| Error::Io { file: path.to_path_buf(), source })
}

/// Reads `manifest.json` from a bundle folder.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let file = dir.join(MANIFEST);
    let bytes = read_file(&file)?;
    serde_json::from_slice(&bytes).map_err(|e| Error::Json { file, message: e.to_string() })
}

/// Checks a file's bytes against the manifest entry of the same name.
pub fn check_hash(dir: &Path, manifest: &Manifest, name: &str, bytes: &[u8]) -> Result<()> {
    let expected = manifest.files.get(name).ok_or_else(|| Error::InvalidField {
        file: dir.join(MANIFEST),
        field: format!("files.{name}"),
        message: "no hash recorded for this file".into(),
    })?;
    let found = sha256_hex(bytes);
    if *expected != found {
        return Err(Error::HashMismatch { file: dir.join(name), expected: expected.clone(), found });
    }
    Ok(())
}

/// The raw, validated contents of a bundle's head.
#[derive(Debug, Clone)]
pub struct HeadBundle {
    /// The parsed `head.json`.
    pub spec: HeadSpec,
    /// Every tensor of the layout, row-major f32, by name.
    pub tensors: BTreeMap<String, Vec<f32>>,
    /// The bundle folder it was read from.
    pub dir: PathBuf,
}

impl HeadBundle {
    /// Reads and validates the head of the bundle in `dir`.
    pub fn read(dir: &Path) -> Result<Self> {
        let manifest = read_manifest(dir)?;
        let json_path = dir.join(HEAD_JSON);
        let json_bytes = read_file(&json_path)?;
        check_hash(dir, &manifest, HEAD_JSON, &json_bytes)?;
        let st_path = dir.join(HEAD_WEIGHTS);
        let st_bytes = read_file(&st_path)?;
        check_hash(dir, &manifest, HEAD_WEIGHTS, &st_bytes)?;

        let spec = parse_spec(&json_path, &json_bytes)?;
        let tensors = parse_tensors(&st_path, &st_bytes, &spec.tensor_shapes())?;
        Ok(Self { spec, tensors, dir: dir.to_path_buf() })
    }
}

/// Parses and validates `head.json` bytes; the schema version is checked
/// before any other field so that a future layout gets the right error.
pub fn parse_spec(file: &Path, bytes: &[u8]) -> Result<HeadSpec> {
    let spec: HeadSpec = parse_versioned_json(file, bytes, SCHEMA_VERSION)?;
    spec.validate(file)?;
    Ok(spec)
}

/// Deserialises a JSON file whose `schema_version` must equal `supported`;
/// the version is read and checked before any other field, so a file of a
/// future layout gets [`Error::SchemaVersion`] rather than a field error.
pub(crate) fn parse_versioned_json<T: serde::de::DeserializeOwned>(
    file: &Path,
    bytes: &[u8],
    supported: u64,
) -> Result<T> {
    let json = |e: serde_json::Error| Error::Json { file: file.to_path_buf(), message: e.to_string() };
    let value: serde_json::Value = serde_json::from_slice(bytes).map_err(json)?;
    let version =
        value.get("schema_version").and_then(serde_json::Value::as_u64).ok_or_else(|| Error::InvalidField {
            file: file.to_path_buf(),
            field: "schema_version".into(),
            message: "missing or not a non-negative integer".into(),
        })?;
    if version != supported {
        return Err(Error::SchemaVersion { file: file.to_path_buf(), found: version, supported });
    }
    serde_json::from_value(value).map_err(json)
}

/// Parses safetensors bytes holding exactly the tensors `expected` (name,
/// shape): each present, f32, of its shape and finite; any other tensor is
/// refused.
pub(crate) fn parse_tensors(
    file: &Path,
    bytes: &[u8],
    expected: &[(String, Vec<usize>)],
) -> Result<BTreeMap<String, Vec<f32>>> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| Error::Safetensors { file: file.to_path_buf(), message: e.to_string() })?;
    for name in st.names() {
        if !expected.iter().any(|(n, _)| n == name) {
            return Err(Error::UnexpectedTensor { file: file.to_path_buf(), tensor: name.to_string() });
        }
    }
    let mut out = BTreeMap::new();
    for (name, shape) in expected.iter().cloned() {
        let view =
            st.tensor(&name).map_err(|_| Error::MissingTensor { file: file.to_path_buf(), tensor: name.clone() })?;
        if view.dtype() != Dtype::F32 {
            return Err(Error::DtypeMismatch {
                file: file.to_path_buf(),
                tensor: name,
                expected: "F32".into(),
                found: format!("{:?}", view.dtype()),
            });
        }
        if view.shape() != shape.as_slice() {
            return Err(Error::ShapeMismatch {
                file: file.to_path_buf(),
                tensor: name,
                expected: shape,
                found: view.shape().to_vec(),
            });
        }
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if let Some(index) = values.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFiniteWeight { file: file.to_path_buf(), tensor: name, index });
        }
        out.insert(name, values);
    }
    Ok(out)
}
