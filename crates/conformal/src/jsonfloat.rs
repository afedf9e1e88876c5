//! JSON spelling of `f64` values that may be infinite.
//!
//! JSON has no infinities. Finite values are written as JSON numbers (serde_json
//! writes the shortest representation that reads back to the same bits); `+inf`
//! and `-inf` are written as the strings `"inf"` and `"-inf"`. NaN is never
//! written by this crate.

use serde::{Deserialize, Deserializer, Serializer};
use serde_json::Value;

/// The JSON value of `x`.
pub(crate) fn to_value(x: f64) -> Value {
    match serde_json::Number::from_f64(x) {
        Some(n) => Value::Number(n),
        None if x == f64::INFINITY => Value::String("inf".into()),
        None if x == f64::NEG_INFINITY => Value::String("-inf".into()),
        None => Value::String("nan".into()),
    }
}

/// The `f64` spelled by `v`, if it spells one.
pub(crate) fn from_value(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) if s == "inf" => Some(f64::INFINITY),
        Value::String(s) if s == "-inf" => Some(f64::NEG_INFINITY),
        _ => None,
    }
}

/// serde `serialize_with` helper.
pub(crate) fn serialize<S: Serializer>(x: &f64, ser: S) -> Result<S::Ok, S::Error> {
    match serde_json::Number::from_f64(*x) {
        Some(_) => ser.serialize_f64(*x),
        None if *x == f64::INFINITY => ser.serialize_str("inf"),
        None if *x == f64::NEG_INFINITY => ser.serialize_str("-inf"),
        None => ser.serialize_str("nan"),
    }
}

/// serde `deserialize_with` helper.
pub(crate) fn deserialize<'de, D: Deserializer<'de>>(de: D) -> Result<f64, D::Error> {
    let v = Value::deserialize(de)?;
    from_value(&v).ok_or_else(|| serde::de::Error::custom(format!("not a number: {v}")))
}
