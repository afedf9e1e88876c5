//! `OB_ISA` is read once per process, so this file (its own test binary)
//! holds a single test that sets it before anything reads it: an unknown
//! value is refused by `Head::load` with an error naming the variable.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use outcome_head::{Error, Head};

#[test]
fn unknown_ob_isa_is_refused_at_load() {
    // SAFETY: the only test of this binary, run before any other thread of
    // it reads the environment.
    unsafe { std::env::set_var("OB_ISA", "avx9") };
    match Head::load(common::golden("d16-default")) {
        Err(Error::InvalidArgument { name: "OB_ISA", message }) => {
            assert!(message.contains("unknown value \"avx9\""), "{message}")
        }
        other => panic!("expected OB_ISA to be refused, got {other:?}"),
    }
    assert!(outcome_head::gemm::isa().is_err());
}
