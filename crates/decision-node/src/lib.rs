#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod bench;
pub mod bundle;
pub mod check;
pub mod clock;
pub mod config;
pub mod decide;
pub mod error;
pub mod golden;
pub mod harness;
pub mod ipc;
pub mod log;
pub mod logger;
pub mod msg;
pub mod pool;
pub mod record;
pub mod replay;
pub mod rng;
pub mod rule;
pub mod schema;
pub mod score;
pub mod sensing;
pub mod session;
pub mod soak;
pub mod store;

pub use bundle::Bundle;
pub use config::NodeConfig;
pub use decide::{Engine, FeedbackOutcome, LatentOutcome, Scored, Workspace};
pub use error::{Error, Result};
pub use msg::{DecisionMsg, FeedbackMsg, LatentMsg, RejectCode, Verdict};
