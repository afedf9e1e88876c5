//! Fuzz target `node_toml`: `decision_node::harness::node_toml` (docs/hardening.md).
#![no_main]

use std::sync::OnceLock;

use decision_node::harness::{node_toml, Fixture};
use libfuzzer_sys::fuzz_target;

static FIXTURE: OnceLock<Fixture> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let fx = FIXTURE.get_or_init(|| Fixture::new().expect("the harness fixture"));
    node_toml(fx, data);
});
