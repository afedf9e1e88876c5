//! Fuzz target `feedback_msg`: `decision_node::harness::feedback_msg` (docs/hardening.md).
#![no_main]

use std::sync::OnceLock;

use decision_node::harness::{feedback_msg, Fixture};
use libfuzzer_sys::fuzz_target;

static FIXTURE: OnceLock<Fixture> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let fx = FIXTURE.get_or_init(|| Fixture::new().expect("the harness fixture"));
    feedback_msg(fx, data);
});
