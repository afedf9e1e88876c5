//! The one error type of the crate.

use std::path::PathBuf;

/// Everything that can go wrong when loading a bundle's head or running it.
///
/// Every bundle variant names the file, and where it applies the tensor or
/// field, so that a refused bundle says exactly what to fix.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A bundle file could not be read (missing, unreadable).
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The file that could not be read.
        file: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A JSON file is not valid JSON or lacks a required field.
    #[error("{file}: invalid JSON: {message}")]
    Json {
        /// The JSON file.
        file: PathBuf,
        /// What the parser reported, including the field where known.
        message: String,
    },
    /// `head.json` carries a schema version this build does not understand.
    #[error("{file}: unknown schema_version {found} (this build reads {supported})")]
    SchemaVersion {
        /// The `head.json` file.
        file: PathBuf,
        /// The version found in the file.
        found: u64,
        /// The version this build reads.
        supported: u64,
    },
    /// A field of `head.json` holds a value the head cannot use.
    #[error("{file}: field `{field}`: {message}")]
    InvalidField {
        /// The `head.json` file.
        file: PathBuf,
        /// The offending field.
        field: String,
        /// Why the value is refused.
        message: String,
    },
    /// The safetensors file is truncated or its header is malformed.
    #[error("{file}: malformed or truncated safetensors file: {message}")]
    Safetensors {
        /// The `.safetensors` file.
        file: PathBuf,
        /// What the safetensors parser reported.
        message: String,
    },
    /// A tensor the head needs is absent from the safetensors file.
    #[error("{file}: missing tensor `{tensor}`")]
    MissingTensor {
        /// The `.safetensors` file.
        file: PathBuf,
        /// The tensor name.
        tensor: String,
    },
    /// The safetensors file holds a tensor the head does not know.
    #[error("{file}: unexpected tensor `{tensor}` (not part of this head layout)")]
    UnexpectedTensor {
        /// The `.safetensors` file.
        file: PathBuf,
        /// The tensor name.
        tensor: String,
    },
    /// A tensor has the wrong shape for the layout in `head.json`.
    #[error("{file}: tensor `{tensor}` has shape {found:?}, expected {expected:?}")]
    ShapeMismatch {
        /// The `.safetensors` file.
        file: PathBuf,
        /// The tensor name.
        tensor: String,
        /// The shape `head.json` implies.
        expected: Vec<usize>,
        /// The shape stored in the file.
        found: Vec<usize>,
    },
    /// A tensor is not stored as little-endian f32.
    #[error("{file}: tensor `{tensor}` has dtype {found}, expected {expected}")]
    DtypeMismatch {
        /// The `.safetensors` file.
        file: PathBuf,
        /// The tensor name.
        tensor: String,
        /// The dtype the head needs.
        expected: String,
        /// The dtype stored in the file.
        found: String,
    },
    /// A weight is NaN or infinite.
    #[error("{file}: tensor `{tensor}` has a non-finite value at flat index {index}")]
    NonFiniteWeight {
        /// The `.safetensors` file.
        file: PathBuf,
        /// The tensor name.
        tensor: String,
        /// Flat (row-major) index of the first non-finite value.
        index: usize,
    },
    /// A file's sha256 differs from the one recorded in `manifest.json`.
    #[error("{file}: sha256 {found} does not match manifest.json ({expected})")]
    HashMismatch {
        /// The file whose hash differs.
        file: PathBuf,
        /// The hash recorded in the manifest.
        expected: String,
        /// The hash of the file on disk.
        found: String,
    },
    /// An input array passed to the head has the wrong length or shape.
    #[error("input `{name}`: expected {expected}, found {found}")]
    InputShape {
        /// The argument name.
        name: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// What was passed.
        found: String,
    },
    /// A scalar argument is out of its allowed range.
    #[error("argument `{name}`: {message}")]
    InvalidArgument {
        /// The argument name.
        name: &'static str,
        /// Why the value is refused.
        message: String,
    },
    /// An input array holds NaN or infinity.
    #[error("input `{name}` has a non-finite value at flat index {index}")]
    NonFiniteInput {
        /// The argument name.
        name: &'static str,
        /// Flat index of the first non-finite value.
        index: usize,
    },
    /// A gripper descriptor component outside the family range the head was trained on.
    #[error("gripper `{field}` = {value} is outside the family the head was trained on [{min}, {max}]")]
    GripperOutOfRange {
        /// The component's name (head.json `gripper.names`).
        field: String,
        /// The value given.
        value: f32,
        /// Smallest value of the family.
        min: f32,
        /// Largest value of the family.
        max: f32,
    },
    /// A head conditioned on the gripper was used before its gripper was set, or a gripper was
    /// given to a head of one gripper.
    #[error("gripper: {message}")]
    Gripper {
        /// What is wrong.
        message: String,
    },
    /// A probe update (Eq. tta) left the finite range: a gradient or an
    /// iterate became NaN or infinite.
    #[error("probe update diverged at step {step} (objective {loss} before that step)")]
    ProbeDiverged {
        /// The 0-based step whose update was not finite.
        step: usize,
        /// The Monte-Carlo objective at the start of that step.
        loss: f64,
    },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, Error>;
