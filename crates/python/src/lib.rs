//! pyo3 bindings of the outcome-bottleneck crates, imported in Python as
//! `outcome_bottleneck` (this native module is `outcome_bottleneck._native`).
//!
//! The bindings only convert types and errors: every computation lives in the
//! library crates. Each Rust error variant maps to one Python exception class,
//! defined next to the binding of the crate that owns the error.

use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

// The root of every exception the bindings raise; each area's base (`HeadError`,
// `ConformalError`, `WrenchError`) derives from it, so `except OutcomeBottleneckError`
// catches any of them (and, as before, `except ValueError`).
create_exception!(
    outcome_bottleneck,
    OutcomeBottleneckError,
    PyValueError,
    "Root of every outcome_bottleneck exception (a ValueError)."
);

mod conformal;
mod convert;
mod head;
mod wrench;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("OutcomeBottleneckError", m.py().get_type::<OutcomeBottleneckError>())?;
    head::register(m)?;
    conformal::register(m)?;
    wrench::register(m)?;
    Ok(())
}
