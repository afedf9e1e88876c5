//! The error type of the library part of the crate.

use std::path::PathBuf;

/// Everything that can stop the node from starting, or a log from being read.
/// Malformed *messages* are not errors: they get verdict 3 and a reject code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The node config is not valid TOML or has an unknown or mistyped key.
    #[error("{file}: {message}")]
    ConfigParse {
        /// The config file.
        file: PathBuf,
        /// What the TOML reader reported (it names the key).
        message: String,
    },
    /// A config value is out of its allowed range.
    #[error("{file}: field `{field}`: {reason}")]
    ConfigField {
        /// The config file.
        file: PathBuf,
        /// The dotted key, e.g. `decision.k`.
        field: String,
        /// Why the value is refused.
        reason: String,
    },
    /// The bundle's head is refused (the message names the file and tensor or field).
    #[error("bundle head: {0}")]
    Head(#[from] outcome_head::Error),
    /// The bundle's acquisition files are refused (the message names the file
    /// and tensor or field).
    #[error("bundle acquisition: {0}")]
    Acquisition(outcome_head::Error),
    /// The bundle's calibration is refused (the message names the file and field).
    #[error("bundle calibration: {0}")]
    Calibration(#[from] conformal::Error),
    /// A bundle file is inconsistent with the bundle manifest or the head.
    #[error("{file}: field `{field}`: {reason}")]
    BundleField {
        /// The bundle file.
        file: PathBuf,
        /// The field.
        field: String,
        /// Why it is refused.
        reason: String,
    },
    /// The MCAP writer or reader failed.
    #[error("{file}: MCAP: {message}")]
    Mcap {
        /// The log file.
        file: PathBuf,
        /// What the MCAP library reported.
        message: String,
    },
    /// A log record does not have the expected content.
    #[error("{file}: message {index} on {topic}: {reason}")]
    LogRecord {
        /// The log file.
        file: PathBuf,
        /// Index of the message in file order.
        index: usize,
        /// Its channel.
        topic: String,
        /// What is wrong.
        reason: String,
    },
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {0}")]
    Ipc(String),
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, Error>;
