//! Array conversions shared by the binding modules.

use numpy::PyReadonlyArrayDyn;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

/// The dtype of a numpy array, or the Python type name of anything else,
/// for error messages.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    match obj.getattr("dtype").and_then(|d| d.str()) {
        Ok(d) => format!("dtype {d}"),
        Err(_) => obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "unknown".into()),
    }
}

/// A float64/float32 numpy array (any shape) or a sequence of floats, as
/// (shape, f64 values).
pub fn floats(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<f64>)> {
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f64>>() {
        let v = a.as_array();
        return Ok((v.shape().to_vec(), v.iter().copied().collect()));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f32>>() {
        let v = a.as_array();
        return Ok((v.shape().to_vec(), v.iter().map(|&x| f64::from(x)).collect()));
    }
    if let Ok(v) = obj.extract::<Vec<f64>>() {
        return Ok((vec![v.len()], v));
    }
    Err(PyTypeError::new_err(format!(
        "{name} must be a float64 or float32 numpy array (or a sequence of floats), got {}",
        type_name(obj)
    )))
}
