#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod acquisition;
mod aligned;
pub mod bundle;
pub mod error;
pub mod features;
pub mod gemm;
pub mod head;
mod kernels;
pub mod mixture;
pub mod peak;
pub mod rho;
pub mod tta;

pub use acquisition::{Acquisition, AcquisitionScratch, AcquisitionSpec, argmax_first};
pub use bundle::{GripperSpec, HeadBundle, HeadSpec, Manifest, N_OUTPUTS, OUTPUT_NAMES, SCHEMA_VERSION};
pub use error::{Error, Result};
pub use features::ActionFeatures;
pub use gemm::{Isa, active_isa};
pub use head::{Head, Scratch};
pub use mixture::{
    LogLik, Mixture, Outcome, d_marg, d_post, rng_for, sample_latents, scale_normals, standard_normals, success_moments,
};
pub use rho::{RHO_KEY_TAG, Rho, RhoRotation};
pub use tta::{Assimilation, Gaussian, HeadProbe, ProbeLikelihood, TtaConfig};
