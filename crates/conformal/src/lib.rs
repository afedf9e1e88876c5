#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod aci;
mod calibrator;
pub mod diagnostics;
mod error;
mod file;
pub mod jsonfloat;
mod rank;
mod scenes;
mod split;

pub use aci::{Aci, AciConfig, AciState, AciStep, Projection};
pub use calibrator::{AllPairs, Calibrator, OnePerScene, SelectedAction};
pub use error::{Error, Result};
pub use rank::{conformal_rank, min_calibration_size};
pub use scenes::{Scenes, check_labels, check_probabilities, check_probability, labels_from_ints};
pub use split::{AcceptRule, Calibration, Filter, PredictionSet, Protocol, Regime, pair_scores, score};
