//! Fuzz target `mcap_log`: `decision_node::harness::mcap_log` (docs/hardening.md).
#![no_main]

use std::sync::OnceLock;

use decision_node::harness::{mcap_log, Fixture};
use libfuzzer_sys::fuzz_target;

static FIXTURE: OnceLock<Fixture> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let fx = FIXTURE.get_or_init(|| Fixture::new().expect("the harness fixture"));
    mcap_log(fx, data);
});
