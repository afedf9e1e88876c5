//! The one error type of the crate.

use std::path::PathBuf;

/// Everything that can go wrong in the analytic tier. A grasp whose pads miss
/// the box is not an error: it is the typed outcome [`crate::Miss`].
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A coordinate of a 14-D object state (Eq. state) is NaN or infinite.
    #[error("state coordinate {index} is not finite ({value})")]
    NonFiniteState {
        /// Index into `(t, r, log e, log mu_f, log m, c)`.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A coordinate of a 7-D grasp action (Eq. action) is NaN or infinite.
    #[error("action coordinate {index} is not finite ({value})")]
    NonFiniteAction {
        /// Index into `(t_a, r_a, w)`.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A box half-extent is zero, negative, or overflows once exponentiated.
    #[error("half-extent along box axis {axis} must be positive and finite, got {value}")]
    NonPositiveExtent {
        /// Box axis 0, 1 or 2.
        axis: usize,
        /// The half-extent in metres.
        value: f64,
    },
    /// The Coulomb friction coefficient is zero, negative or not finite.
    #[error("friction coefficient must be positive and finite, got {value}")]
    NonPositiveFriction {
        /// The friction coefficient.
        value: f64,
    },
    /// The object mass is zero, negative or not finite.
    #[error("mass must be positive and finite, got {value_kg} kg")]
    NonPositiveMass {
        /// The mass in kilograms.
        value_kg: f64,
    },
    /// The gripper opening of an action is negative.
    #[error("gripper opening must be non-negative, got {width_m} m")]
    NegativeWidth {
        /// The requested opening in metres.
        width_m: f64,
    },
    /// The gripper opening of an action exceeds the gripper's maximum opening.
    #[error("gripper opening {width_m} m exceeds the maximum opening {max_opening_m} m")]
    WidthAboveMaximum {
        /// The requested opening in metres.
        width_m: f64,
        /// The maximum opening of the configured gripper in metres.
        max_opening_m: f64,
    },
    /// An oriented bounding box was requested for an empty point set.
    #[error("cannot fit a bounding box to an empty point set")]
    EmptyPointSet,
    /// A point handed to the bounding-box fit is NaN or infinite.
    #[error("point {index} of the point set is not finite")]
    NonFinitePoint {
        /// Index of the point.
        index: usize,
    },
    /// Two inputs that must have matching sizes do not.
    #[error("{what}: expected {expected}, found {found}")]
    ShapeMismatch {
        /// What was being compared.
        what: &'static str,
        /// The size the call needed.
        expected: usize,
        /// The size it got.
        found: usize,
    },
    /// The gripper configuration file could not be read.
    #[error("cannot read gripper config {}: {source}", file.display())]
    ConfigRead {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A field of the gripper configuration is missing, mistyped or out of range.
    #[error("gripper config {}: field `{field}`: {reason}", file.display())]
    InvalidConfig {
        /// The file (or a label for text that came from elsewhere).
        file: PathBuf,
        /// The dotted field name, e.g. `gripper.max_opening_m`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A numerical option (step, tolerance) is not positive and finite.
    #[error("option `{name}` must be positive and finite, got {value}")]
    InvalidOption {
        /// The option name.
        name: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A probe map returned a NaN or infinite output.
    #[error("probe map output {index} is not finite ({value})")]
    NonFiniteProbeOutput {
        /// Index of the output coordinate.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A bounding-box fit was asked for by a name that is not one of [`crate::ObbFit`]'s.
    #[error("unknown bounding-box fit {name:?}: expected \"best\", \"pca\" or \"refined\"")]
    UnknownObbFit {
        /// The name as given.
        name: String,
    },
    /// A user-supplied probe map failed (for example a Python callable raised).
    #[error("probe map failed: {message}")]
    ProbeMapFailed {
        /// The failure as reported by the probe map.
        message: String,
    },
}
