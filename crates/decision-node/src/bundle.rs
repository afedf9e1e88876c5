//! The parts of an exported bundle (docs/training.md, "Bundle") the node uses: the head
//! (loaded and validated by `outcome-head`), `calibration.json` (read by
//! `conformal`), and `manifest.json`, whose sha256 of `calibration.json` is
//! checked here when the manifest lists it. The optional acquisition files
//! (`acquisition.json` + `acquisition.safetensors`, docs/sensing.md) are
//! loaded by `outcome_head::Acquisition` when present; without them sensing
//! is disabled.

use std::path::{Path, PathBuf};

use conformal::Calibration;
use outcome_head::bundle::{MANIFEST, sha256_hex};
use outcome_head::{Acquisition, Head};

use crate::config::latent_dim_fits;
use crate::error::{Error, Result};

/// File name of the calibration inside a bundle.
pub const CALIBRATION: &str = "calibration.json";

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
    /// `manifest.json` as parsed JSON.
    pub manifest: serde_json::Value,
    /// sha256 of `manifest.json` (identifies the bundle in the log).
    pub manifest_sha256: String,
    /// sha256 of the calibration file.
    pub calibration_sha256: String,
}

impl Bundle {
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
        Ok(Self {
            dir,
            head,
            calibration,
            acquisition,
            manifest,
            manifest_sha256: sha256_hex(&manifest_bytes),
            calibration_sha256,
        })
    }
}
