//! Fuzz target `acquisition_json`: `decision_node::harness::acquisition_json` (docs/hardening.md).
#![no_main]

use std::sync::OnceLock;

use decision_node::harness::{acquisition_json, Fixture};
use libfuzzer_sys::fuzz_target;

static FIXTURE: OnceLock<Fixture> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let fx = FIXTURE.get_or_init(|| Fixture::new().expect("the harness fixture"));
    acquisition_json(fx, data);
});
