//! The one error type of the crate.

use std::path::PathBuf;

/// Everything that can go wrong in this crate. Each variant names the
/// offending value; the Python bindings map each variant to one exception
/// class (a subclass of `ConformalError`, itself a `ValueError`).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A predicted success probability `s` is NaN or infinite.
    #[error("s[{index}] = {value} is not finite")]
    NonFiniteScore {
        /// Flat index of the offending value.
        index: usize,
        /// The value itself.
        value: f64,
    },
    /// A predicted success probability `s` lies outside `[0, 1]`.
    #[error("s[{index}] = {value} lies outside [0, 1]")]
    ScoreOutOfRange {
        /// Flat index of the offending value.
        index: usize,
        /// The value itself.
        value: f64,
    },
    /// A success label is neither 0 nor 1.
    #[error("label[{index}] = {label} is neither 0 nor 1")]
    InvalidLabel {
        /// Flat index of the offending label.
        index: usize,
        /// The label as given.
        label: i64,
    },
    /// The miscoverage level `alpha` is not a number strictly inside `(0, 1)`.
    #[error("alpha = {alpha} is not inside the open interval (0, 1)")]
    InvalidAlpha {
        /// The level as given.
        alpha: f64,
    },
    /// An ACI level `alpha_t` (initial level or a level asked for) is not finite.
    #[error("ACI level alpha_t = {alpha_t} is not finite")]
    InvalidLevel {
        /// The level as given.
        alpha_t: f64,
    },
    /// The ACI step size `gamma` is not a finite number `> 0`.
    #[error("ACI step size gamma = {gamma} is not a finite number > 0")]
    InvalidGamma {
        /// The step size as given.
        gamma: f64,
    },
    /// The ACI projection interval is not `lower < upper` with both finite.
    #[error("ACI projection interval [{lower}, {upper}] is not a finite interval with lower < upper")]
    InvalidProjection {
        /// Lower end as given.
        lower: f64,
        /// Upper end as given.
        upper: f64,
    },
    /// The calibration set has no exchangeable unit (no scene, no score).
    #[error("the calibration set is empty")]
    EmptyCalibration,
    /// A diagnostic was asked of an empty sequence or an empty set of scenes.
    #[error("{what} is empty")]
    EmptyInput {
        /// Which input.
        what: &'static str,
    },
    /// `n < ceil(1/alpha - 1)`: no finite order statistic gives coverage `1 - alpha`,
    /// so the construction is vacuous and is refused rather than clamped.
    #[error("calibration set of n = {n} is too small for alpha = {alpha}: needs n >= ceil(1/alpha - 1) = {required}")]
    CalibrationTooSmall {
        /// Number of calibration scores.
        n: usize,
        /// The level asked for.
        alpha: f64,
        /// The smallest admissible `n` (saturates at `u64::MAX`).
        required: u64,
    },
    /// Array lengths or shapes do not agree.
    #[error("shape mismatch in {what}: expected {expected}, found {found}")]
    ShapeMismatch {
        /// Which input.
        what: &'static str,
        /// The length or count expected.
        expected: usize,
        /// The length or count found.
        found: usize,
    },
    /// A diagnostic window or segment length is 0 or longer than the sequence.
    #[error("window of length {window} does not fit a sequence of length {len}")]
    InvalidWindow {
        /// The window or segment length asked for.
        window: usize,
        /// The length of the sequence.
        len: usize,
    },
    /// A calibration score given to [`crate::Calibration::from_scores`] is NaN,
    /// `+inf`, or `-inf` under a protocol whose scores are finite.
    #[error("calibration score[{index}] = {value} is not admissible for protocol {protocol}")]
    InadmissibleScore {
        /// Index of the offending score.
        index: usize,
        /// The score itself.
        value: f64,
        /// The protocol's name as written in `calibration.json`.
        protocol: &'static str,
    },
    /// `calibration.json` could not be read or written.
    #[error("calibration file {}: {source}", path.display())]
    CalibrationIo {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// `calibration.json` is not valid JSON.
    #[error("calibration file {}: not JSON: {source}", path.display())]
    CalibrationJson {
        /// The file.
        path: PathBuf,
        /// The underlying parse error.
        #[source]
        source: serde_json::Error,
    },
    /// A field of `calibration.json` is missing, has the wrong type, or is
    /// inconsistent with the others.
    #[error("calibration file {}: field `{field}`: {reason}", path.display())]
    CalibrationField {
        /// The file.
        path: PathBuf,
        /// The field (with an index for array elements, e.g. `scores[3]`).
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A protocol name is none of those written in `calibration.json`.
    #[error("protocol must be \"one-per-scene\", \"all-pairs\" or \"selected-action\", got {name:?}")]
    UnknownProtocol {
        /// The name as given.
        name: String,
    },
    /// The one-per-scene protocol was asked for without the seed of its
    /// candidate randomisation.
    #[error("the one-per-scene protocol needs a seed")]
    MissingSeed,
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, Error>;
