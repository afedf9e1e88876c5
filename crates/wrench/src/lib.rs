#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod contact;
pub mod error;
pub mod gripper;
pub mod ident;
pub mod margin;
pub mod obb;
pub mod quality;
pub mod state;
pub mod wrench_space;

pub use contact::{Contact, GraspContacts, Jaw, MISS_CODE_NAMES, Miss, grasp_contacts};
pub use error::Error;
pub use gripper::GripperConfig;
pub use ident::{
    AnalyticProbeMap, Jacobian, JacobianOptions, ProbeMap, RankKernel, identifiability, jacobian, principal_angles,
    rank_and_kernel,
};
pub use margin::{GraspEvaluation, GraspLabel, evaluate, evaluate_batch, evaluate_vectors};
pub use obb::{Obb, ObbFit, ObbMethod, fit_obb, fit_obb_pca, fit_obb_refined};
pub use state::{ACTION_DIM, GraspAction, ObjectState, STATE_DIM, rotation_from_axis_angle};
