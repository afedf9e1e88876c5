//! Fuzz target `bundle_dir`: `decision_node::harness::bundle_dir` (docs/hardening.md).
#![no_main]

use std::sync::OnceLock;

use decision_node::harness::{bundle_dir, Fixture};
use libfuzzer_sys::fuzz_target;

static FIXTURE: OnceLock<Fixture> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let fx = FIXTURE.get_or_init(|| Fixture::new().expect("the harness fixture"));
    bundle_dir(fx, data);
});
