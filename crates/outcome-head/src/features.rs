//! The action chart: the features of a 7-D action that the head's action MLP
//! reads, before the normalisation by `action_mean`/`action_std`.
//!
//! An action is `a = (t_a (3), r_a (3), w)` with `r_a` the axis-angle vector
//! of the gripper's rotation (world from gripper, Eq. action). Axis-angle is
//! discontinuous at rotation angle pi: `+pi n` and `-pi n` are the same
//! rotation, and a top-down grasp (gripper z onto world -z) sits exactly
//! there, so two nearly identical grasps can get far-apart `r_a`. The
//! `rot6d` chart replaces `r_a` by the first and third columns of
//! `R = exp([r_a]_x)`, a continuous function of the rotation:
//!
//! | `action_features` in `head.json` | features | count |
//! |---|---|---|
//! | `"axis_angle"` (the default when the field is absent) | `(t_a, r_a, w)` | 7 |
//! | `"rot6d"` | `(t_a, R e_1, R e_3, w)` | 10 |
//!
//! `R` is Rodrigues' formula in f32, `R = cos(theta) I + A [r]_x + B r r^T`
//! with `theta = |r|`, `A = sin(theta) / theta`,
//! `B = (1 - cos(theta)) / theta^2 = 2 (sin(theta/2) / theta)^2` and
//! `cos(theta) = 1 - B theta^2`; for `theta^2 < 1e-6` the series
//! `A = 1 - theta^2/6`, `B = 1/2 - theta^2/24`. The PyTorch reference
//! (`obtrain.head.action_features`) evaluates the same expressions.

use std::path::Path;

use crate::error::{Error, Result};

/// Below this squared angle the Rodrigues coefficients use their series.
const SMALL_ANGLE_SQ: f32 = 1e-6;

/// The feature map applied to each action before the normalisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActionFeatures {
    /// The raw action, 7 features (the layout before the field existed).
    #[default]
    AxisAngle,
    /// Translation, first and third columns of the rotation matrix, width:
    /// 10 features, continuous in the rotation.
    Rot6d,
}

impl ActionFeatures {
    /// Every chart, in the order of [`ActionFeatures::NAMES`].
    pub const ALL: [ActionFeatures; 2] = [ActionFeatures::AxisAngle, ActionFeatures::Rot6d];
    /// The `head.json` names of the charts.
    pub const NAMES: [&'static str; 2] = ["axis_angle", "rot6d"];

    /// The chart's name in `head.json`.
    pub fn name(self) -> &'static str {
        match self {
            ActionFeatures::AxisAngle => "axis_angle",
            ActionFeatures::Rot6d => "rot6d",
        }
    }

    /// The chart named `name`, if any.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// The chart named `name`, or [`Error::InvalidField`] naming `file` and
    /// the field `action_features`.
    pub fn from_name(file: &Path, name: &str) -> Result<Self> {
        Self::parse(name).ok_or_else(|| Error::InvalidField {
            file: file.to_path_buf(),
            field: "action_features".into(),
            message: format!("unknown action chart {name:?} (known: {:?})", Self::NAMES),
        })
    }

    /// Number of features per action.
    pub fn dim(self) -> usize {
        match self {
            ActionFeatures::AxisAngle => 7,
            ActionFeatures::Rot6d => 10,
        }
    }

    /// Writes the features of one 7-D `action` to `out` ([`Self::dim`] values).
    ///
    /// # Panics
    /// If `action` has fewer than 7 or `out` fewer than [`Self::dim`] values.
    pub fn map(self, action: &[f32], out: &mut [f32]) {
        match self {
            ActionFeatures::AxisAngle => out[..7].copy_from_slice(&action[..7]),
            ActionFeatures::Rot6d => {
                let [c1, c3] = rotation_columns([action[3], action[4], action[5]]);
                out[..3].copy_from_slice(&action[..3]);
                out[3..6].copy_from_slice(&c1);
                out[6..9].copy_from_slice(&c3);
                out[9] = action[6];
            }
        }
    }
}

/// The first and third columns of `R = exp([r]_x)` (Rodrigues, f32).
pub fn rotation_columns(r: [f32; 3]) -> [[f32; 3]; 2] {
    let [x, y, z] = r;
    let t2 = x * x + y * y + z * z;
    let (a, b) = if t2 < SMALL_ANGLE_SQ {
        (1.0 - t2 / 6.0, 0.5 - t2 / 24.0)
    } else {
        let t = t2.sqrt();
        let half = (0.5 * t).sin() / t;
        (t.sin() / t, 2.0 * half * half)
    };
    let c = 1.0 - b * t2;
    [[c + b * x * x, a * z + b * x * y, -a * y + b * x * z], [a * y + b * x * z, -a * x + b * y * z, c + b * z * z]]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The full matrix by the textbook formula in f64, for reference.
    fn rodrigues_f64(r: [f64; 3]) -> [[f64; 3]; 3] {
        let t = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        let n = [r[0] / t, r[1] / t, r[2] / t];
        let k = [[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]];
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                let k2: f64 = (0..3).map(|l| k[i][l] * k[l][j]).sum();
                m[i][j] = if i == j { 1.0 } else { 0.0 } + t.sin() * k[i][j] + (1.0 - t.cos()) * k2;
            }
        }
        m
    }

    #[test]
    fn columns_match_the_textbook_formula() {
        for r in [[0.3, -0.2, 0.9], [3.1, 0.05, -0.1], [-1.0, 2.0, 0.5], [0.0, 0.0, std::f64::consts::PI]] {
            let m = rodrigues_f64(r);
            let [c1, c3] = rotation_columns([r[0] as f32, r[1] as f32, r[2] as f32]);
            for i in 0..3 {
                assert!((c1[i] as f64 - m[i][0]).abs() < 1e-6, "{r:?} c1[{i}]");
                assert!((c3[i] as f64 - m[i][2]).abs() < 1e-6, "{r:?} c3[{i}]");
            }
        }
    }

    #[test]
    fn small_angles_use_the_series_and_stay_finite() {
        assert_eq!(rotation_columns([0.0; 3]), [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        let [c1, c3] = rotation_columns([1e-4, -2e-4, 3e-4]);
        // First order: R e_1 = e_1 + r x e_1 = (1, r_z, -r_y), R e_3 = (r_y, -r_x, 1).
        let want = [[1.0, 3e-4, 2e-4], [-2e-4, -1e-4, 1.0]];
        for (got, want) in [c1, c3].iter().zip(want) {
            for i in 0..3 {
                assert!((got[i] - want[i]).abs() < 1e-7, "{got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn names_round_trip_and_unknown_is_refused() {
        for f in ActionFeatures::ALL {
            assert_eq!(ActionFeatures::from_name(Path::new("h.json"), f.name()).unwrap(), f);
        }
        match ActionFeatures::from_name(Path::new("h.json"), "quaternion") {
            Err(Error::InvalidField { file, field, message }) => {
                assert_eq!(file, Path::new("h.json"));
                assert_eq!(field, "action_features");
                assert!(message.contains("quaternion"), "{message}");
            }
            other => panic!("expected InvalidField, got {other:?}"),
        }
    }
}
