//! pyo3 bindings of the outcome-bottleneck crates, imported in Python as
//! `outcome_bottleneck` (this native module is `outcome_bottleneck._native`).
//!
//! The bindings only convert types and errors: every computation lives in the
//! library crates. Each Rust error variant maps to one Python exception class,
//! defined next to the binding of the crate that owns the error.

use pyo3::prelude::*;

mod conformal;
mod convert;
mod head;
mod wrench;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    head::register(m)?;
    conformal::register(m)?;
    wrench::register(m)?;
    Ok(())
}
