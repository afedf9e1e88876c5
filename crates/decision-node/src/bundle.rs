//! The parts of an exported bundle (docs/training.md, "Bundle") the node uses: the head
//! (loaded and validated by `outcome-head`), `calibration.json` (read by
//! `conformal`), and `manifest.json`, whose sha256 of `calibration.json` is
//! checked here when the manifest lists it. The optional acquisition files
//! (`acquisition.json` + `acquisition.safetensors`, docs/sensing.md) are
//! loaded by `outcome_head::Acquisition` when present; without them sensing
//! is disabled. The optional `sensing.json` (`obtrain sense-threshold`)
//! records the sense threshold tau_U a config with `decision.tau_u =
//! "bundle"` takes.

use std::path::{Path, PathBuf};

use conformal::Calibration;
use outcome_head::bundle::{MANIFEST, sha256_hex};
use outcome_head::{Acquisition, Head};

use crate::config::latent_dim_fits;
use crate::error::{Error, Result};

/// File name of the calibration inside a bundle.
pub const CALIBRATION: &str = "calibration.json";

/// File name of the sense threshold inside a bundle (`obtrain sense-threshold`).
pub const SENSING: &str = "sensing.json";

/// The bundle's `sensing.json`: the sense threshold tau_U derived from a
/// calibration fold (a quantile of U there), which a node config with
/// `decision.tau_u = "bundle"` takes.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensing {
    /// The threshold (finite, >= 0).
    pub tau_u: f64,
    /// The whole record (quantile, fold, K, seed, views, dataset hash, ...).
    pub record: serde_json::Value,
    /// sha256 of the file.
    pub sha256: String,
}

impl Sensing {
    /// Reads `dir/sensing.json` when present; its sha256 must match the
    /// manifest's when the manifest lists it.
    ///
    /// # Errors
    /// [`Error::Io`], or [`Error::BundleField`] for malformed JSON, a missing
    /// or bad `tau_u`, or a hash that differs from the manifest's.
    pub fn load_optional(dir: &Path, manifest: &serde_json::Value) -> Result<Option<Self>> {
        let path = dir.join(SENSING);
        if !path.is_file() {
            return Ok(None);
        }
        let bytes = std::fs::read(&path).map_err(|source| Error::Io { file: path.clone(), source })?;
        let sha256 = sha256_hex(&bytes);
        if let Some(expected) = manifest.pointer("/files/sensing.json").and_then(|v| v.as_str())
            && expected != sha256
        {
            return Err(Error::BundleField {
                file: dir.join(MANIFEST),
                field: "files.sensing.json".into(),
                reason: format!("sha256 {expected} does not match {} ({sha256})", path.display()),
            });
        }
        let bad = |field: &str, reason: String| Error::BundleField { file: path.clone(), field: field.into(), reason };
        let record: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| bad("(root)", e.to_string()))?;
        let tau_u = match record.get("tau_u") {
            None => return Err(bad("tau_u", "missing".into())),
            Some(v) => v.as_f64().ok_or_else(|| bad("tau_u", format!("{v} is not a number")))?,
        };
        if !(tau_u.is_finite() && tau_u >= 0.0) {
            return Err(bad("tau_u", format!("{tau_u} must be finite and >= 0")));
        }
        Ok(Some(Self { tau_u, record, sha256 }))
    }
}

/// A loaded bundle.
#[derive(Debug, Clone)]
pub struct Bundle {
    /// The bundle folder.
    pub dir: PathBuf,
    /// The outcome head.
    pub head: Head,
    /// The conformal calibration.
    pub calibration: Calibration,
    /// The acquisition regressor alpha_omega, when the bundle has one.
    pub acquisition: Option<Acquisition>,
    /// The recorded sense threshold (`sensing.json`), when the bundle has one.
    pub sensing: Option<Sensing>,
    /// `manifest.json` as parsed JSON.
    pub manifest: serde_json::Value,
    /// sha256 of `manifest.json` (identifies the bundle in the log).
    pub manifest_sha256: String,
    /// sha256 of the calibration file.
    pub calibration_sha256: String,
}

impl Bundle {
    /// Gives the head the gripper the node decides for (issue 19): `node.gripper_descriptor` when
    /// set (a replayed config), else the descriptor of the gripper file `node.gripper`, which is
    /// then recorded in `node.gripper_descriptor` (so `/ob/config` logs g).
    ///
    /// # Errors
    /// [`Error::ConfigField`] naming `config_file` and `node.gripper` when the head is conditioned
    /// on the gripper and none is given, or is of one gripper and one is given; the gripper file's
    /// own errors (file and field); a component outside the family the head was trained on, naming
    /// the gripper file and the component (`gripper.max_grip_force_n`, ...).
    pub fn apply_gripper(&mut self, cfg: &mut crate::config::NodeConfig, config_file: &Path) -> Result<()> {
        let n = &mut cfg.node;
        let field =
            |reason: String| Error::ConfigField { file: config_file.into(), field: "node.gripper".into(), reason };
        let Some(spec) = self.head.spec().gripper.clone() else {
            if !n.gripper.as_os_str().is_empty() || n.gripper_descriptor.is_some() {
                return Err(field(format!(
                    "the bundle's head is of one gripper ({} has no gripper block: it decides for the gripper it \
                     was trained on); remove node.gripper",
                    self.dir.join("head.json").display()
                )));
            }
            return Ok(());
        };
        let (g, source) = match (&n.gripper_descriptor, n.gripper.as_os_str().is_empty()) {
            (Some(g), _) => (g.clone(), config_file.to_path_buf()),
            (None, true) => {
                return Err(field(format!(
                    "the bundle's head is conditioned on the gripper (head.json gripper: {}); name the gripper \
                     file of the hand",
                    spec.names.join(", ")
                )));
            }
            (None, false) => {
                let grip = wrench::GripperConfig::load(&n.gripper).map_err(|e| Error::ConfigField {
                    file: n.gripper.clone(),
                    field: "gripper".into(),
                    reason: e.to_string(),
                })?;
                if spec.names.iter().map(String::as_str).ne(wrench::gripper::DESCRIPTOR) {
                    return Err(Error::BundleField {
                        file: self.dir.join("head.json"),
                        field: "gripper.names".into(),
                        reason: format!(
                            "{:?} is not the gripper descriptor {:?} a gripper file gives",
                            spec.names,
                            wrench::gripper::DESCRIPTOR
                        ),
                    });
                }
                (grip.descriptor().iter().map(|&x| x as f32).collect(), n.gripper.clone())
            }
        };
        self.head.set_gripper(&g).map_err(|e| match e {
            outcome_head::Error::GripperOutOfRange { field: name, value, min, max } => Error::ConfigField {
                file: source.clone(),
                field: format!("gripper.{name}"),
                reason: format!(
                    "{value} is outside the family the bundle's head was trained on [{min}, {max}] ({})",
                    self.dir.join("head.json").display()
                ),
            },
            other => Error::ConfigField {
                file: source.clone(),
                field: "node.gripper_descriptor".into(),
                reason: other.to_string(),
            },
        })?;
        n.gripper_descriptor = Some(g);
        Ok(())
    }

    /// Loads `dir`, with the calibration at `calibration` (default
    /// `dir/calibration.json`).
    ///
    /// # Errors
    /// Any head or calibration error (naming the file and tensor or field),
    /// or [`Error::BundleField`] for a latent dimension above 64 or a
    /// calibration whose hash differs from the manifest's.
    pub fn load(dir: impl AsRef<Path>, calibration: Option<&Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        let head = Head::load(&dir)?;
        if !latent_dim_fits(head.latent_dim()) {
            return Err(Error::BundleField {
                file: dir.join("head.json"),
                field: "latent_dim".into(),
                reason: format!("{} does not fit the 64 entries of LatentMsg.mu", head.latent_dim()),
            });
        }
        let manifest_path = dir.join(MANIFEST);
        let manifest_bytes =
            std::fs::read(&manifest_path).map_err(|source| Error::Io { file: manifest_path.clone(), source })?;
        let manifest: serde_json::Value = serde_json::from_slice(&manifest_bytes).map_err(|e| Error::BundleField {
            file: manifest_path.clone(),
            field: "(root)".into(),
            reason: e.to_string(),
        })?;
        let cal_path = calibration.map_or_else(|| dir.join(CALIBRATION), Path::to_path_buf);
        let cal_bytes = std::fs::read(&cal_path).map_err(|source| Error::Io { file: cal_path.clone(), source })?;
        let calibration_sha256 = sha256_hex(&cal_bytes);
        if calibration.is_none()
            && let Some(expected) = manifest.pointer("/files/calibration.json").and_then(|v| v.as_str())
            && expected != calibration_sha256
        {
            return Err(Error::BundleField {
                file: manifest_path,
                field: "files.calibration.json".into(),
                reason: format!("sha256 {expected} does not match {} ({calibration_sha256})", cal_path.display()),
            });
        }
        let calibration = Calibration::read_json(&cal_path)?;
        let acquisition = Acquisition::load_optional(&dir).map_err(Error::Acquisition)?;
        let sensing = Sensing::load_optional(&dir, &manifest)?;
        Ok(Self {
            dir,
            head,
            calibration,
            acquisition,
            sensing,
            manifest,
            manifest_sha256: sha256_hex(&manifest_bytes),
            calibration_sha256,
        })
    }
}
