//! pyo3 bindings of the outcome-bottleneck crates, imported in Python as
//! `outcome_bottleneck` (this native module is `outcome_bottleneck._native`).
//!
//! The bindings only convert types and errors: every computation lives in the
//! library crates. Each Rust error variant maps to one Python exception class;
//! the classes, the maps and their registration are generated from the table
//! `crates/python/surface.toml` into `src/surface.rs` (`gen_surface.py`).

use pyo3::prelude::*;

mod conformal;
mod convert;
mod head;
// Generated from ../surface.toml by ../gen_surface.py (the exception classes, the
// variant -> exception maps, their registration); rustfmt leaves it as generated.
#[rustfmt::skip]
mod surface;
mod wrench;

pub use surface::OutcomeBottleneckError;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    surface::register_root(m)?;
    head::register(m)?;
    conformal::register(m)?;
    wrench::register(m)?;
    Ok(())
}
