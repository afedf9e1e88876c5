//! The JSON spelling of floats that may be non-finite: the one Rust
//! implementation of the project's convention.
//!
//! JSON has no NaN or infinities. A finite `f64` is written as a JSON number,
//! the shortest decimal that reads back to the same bits (serde_json with
//! `float_roundtrip`); a finite `f32` as the shortest decimal that reads back
//! to the same `f32`. NaN, `+inf` and `-inf` are written as the JSON strings
//! `"nan"`, `"inf"` and `"-inf"`. A reader accepts a JSON number or exactly
//! one of these three strings, and nothing else (no `"NaN"`, `"Infinity"`,
//! `null`). The sign and payload of a NaN are not kept: `"nan"` reads back as
//! the canonical quiet NaN.
//!
//! Use it as `#[serde(with = "conformal::jsonfloat")]` on an `f64` field,
//! `#[serde(with = "conformal::jsonfloat::f32")]` on an `f32` field,
//! [`to_value`] / [`from_value`] when building a [`serde_json::Value`] by
//! hand, and (feature `schemars`) [`json_schema`] / [`f32::json_schema`] for
//! the field's JSON Schema.

use serde::{Deserializer, Serializer};
use serde_json::Value;

/// The spelling of NaN.
pub const NAN: &str = "nan";
/// The spelling of `+inf`.
pub const INF: &str = "inf";
/// The spelling of `-inf`.
pub const NEG_INF: &str = "-inf";

/// The string spelling of a non-finite `x`; `None` when `x` is finite.
pub fn non_finite_name(x: f64) -> Option<&'static str> {
    if x.is_nan() {
        Some(NAN)
    } else if x == f64::INFINITY {
        Some(INF)
    } else if x == f64::NEG_INFINITY {
        Some(NEG_INF)
    } else {
        None
    }
}

/// The value a string spells: exactly `"nan"`, `"inf"` or `"-inf"`.
pub fn parse_non_finite(s: &str) -> Option<f64> {
    match s {
        NAN => Some(f64::NAN),
        INF => Some(f64::INFINITY),
        NEG_INF => Some(f64::NEG_INFINITY),
        _ => None,
    }
}

/// The JSON value of `x`.
pub fn to_value(x: f64) -> Value {
    match serde_json::Number::from_f64(x) {
        Some(n) => Value::Number(n),
        None => Value::String(non_finite_name(x).unwrap_or(NAN).into()),
    }
}

/// The `f64` spelled by `v` (a number, or one of the three strings), if it spells one.
pub fn from_value(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => parse_non_finite(s),
        _ => None,
    }
}

/// serde `serialize_with` of an `f64`.
///
/// # Errors
/// The serializer's.
pub fn serialize<S: Serializer>(x: &f64, ser: S) -> Result<S::Ok, S::Error> {
    match non_finite_name(*x) {
        None => ser.serialize_f64(*x),
        Some(name) => ser.serialize_str(name),
    }
}

/// serde `deserialize_with` of an `f64`: a number or one of the three strings.
///
/// # Errors
/// Anything else (another string, `null`, a bool, ...).
pub fn deserialize<'de, D: Deserializer<'de>>(de: D) -> Result<f64, D::Error> {
    de.deserialize_any(FloatVisitor)
}

/// The `f32` variant: `#[serde(with = "conformal::jsonfloat::f32")]`.
pub mod f32 {
    use serde::{Deserializer, Serializer};

    /// serde `serialize_with` of an `f32`: finite values as the shortest
    /// decimal that reads back to the same `f32`.
    ///
    /// # Errors
    /// The serializer's.
    pub fn serialize<S: Serializer>(x: &f32, ser: S) -> Result<S::Ok, S::Error> {
        match super::non_finite_name(f64::from(*x)) {
            None => ser.serialize_f32(*x),
            Some(name) => ser.serialize_str(name),
        }
    }

    /// serde `deserialize_with` of an `f32`. serde_json (`float_roundtrip`)
    /// parses the decimal to the nearest `f64`; the cast of the shortest-`f32`
    /// decimal's `f64` gives the original `f32` back.
    ///
    /// # Errors
    /// As [`super::deserialize`].
    pub fn deserialize<'de, D: Deserializer<'de>>(de: D) -> Result<f32, D::Error> {
        super::deserialize(de).map(|x| x as f32)
    }

    /// The JSON Schema of such an `f32`: a number or one of the three strings.
    #[cfg(feature = "schemars")]
    pub fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        super::schema_of("f32, shortest round-trip decimal; non-finite as \"nan\", \"inf\" or \"-inf\"")
    }
}

/// The JSON Schema of such an `f64`: a number or one of the three strings
/// (`#[schemars(schema_with = "conformal::jsonfloat::json_schema")]`).
#[cfg(feature = "schemars")]
pub fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    schema_of("f64, shortest round-trip decimal; non-finite as \"nan\", \"inf\" or \"-inf\"")
}

#[cfg(feature = "schemars")]
fn schema_of(description: &str) -> schemars::Schema {
    schemars::json_schema!({
        "oneOf": [{"type": "number"}, {"enum": [NAN, INF, NEG_INF]}],
        "description": description,
    })
}

struct FloatVisitor;

impl serde::de::Visitor<'_> for FloatVisitor {
    type Value = f64;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "a number or one of \"{NAN}\", \"{INF}\", \"{NEG_INF}\"")
    }

    fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }

    fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<f64, E> {
        parse_non_finite(v).ok_or_else(|| E::invalid_value(serde::de::Unexpected::Str(v), &self))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[derive(serde::Serialize, serde::Deserialize, Debug)]
    struct R {
        #[serde(with = "crate::jsonfloat")]
        x: f64,
        #[serde(with = "crate::jsonfloat::f32")]
        y: f32,
    }

    fn round_trip(x: f64, y: f32) -> (String, R) {
        let text = serde_json::to_string(&R { x, y }).unwrap();
        let back: R = serde_json::from_str(&text).unwrap();
        (text, back)
    }

    #[test]
    fn non_finite_round_trip() {
        let (text, back) = round_trip(f64::NAN, f32::NAN);
        assert_eq!(text, r#"{"x":"nan","y":"nan"}"#);
        assert!(back.x.is_nan() && back.y.is_nan());
        let (text, back) = round_trip(f64::INFINITY, f32::INFINITY);
        assert_eq!(text, r#"{"x":"inf","y":"inf"}"#);
        assert_eq!((back.x, back.y), (f64::INFINITY, f32::INFINITY));
        let (text, back) = round_trip(f64::NEG_INFINITY, f32::NEG_INFINITY);
        assert_eq!(text, r#"{"x":"-inf","y":"-inf"}"#);
        assert_eq!((back.x, back.y), (f64::NEG_INFINITY, f32::NEG_INFINITY));
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let v = to_value(x);
            assert_eq!(v, Value::String(non_finite_name(x).unwrap().into()));
            let y = from_value(&v).unwrap();
            assert!(y.to_bits() == x.to_bits() || (x.is_nan() && y.is_nan()), "{x} -> {v} -> {y}");
        }
    }

    #[test]
    fn finite_values_keep_their_bits() {
        let xs = [0.0, -0.0, 0.1, 1.0 / 3.0, f64::MIN_POSITIVE, 5e-324, f64::MAX, -2.5e300, 42.0];
        for x in xs {
            let (text, back) = round_trip(x, x as f32);
            assert_eq!(back.x.to_bits(), x.to_bits(), "{text}");
            assert_eq!(back.y.to_bits(), (x as f32).to_bits(), "{text}");
            assert_eq!(from_value(&to_value(x)).unwrap().to_bits(), x.to_bits());
        }
        assert_eq!(round_trip(0.1, 0.1).0, r#"{"x":0.1,"y":0.1}"#);
        // f32: many bit patterns, through the f64 parse and the cast.
        let mut s: u32 = 0x9E37_79B9;
        for _ in 0..100_000 {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            let y = f32::from_bits(s);
            if y.is_finite() {
                assert_eq!(round_trip(0.0, y).1.y.to_bits(), y.to_bits(), "{y:e}");
            }
        }
    }

    #[test]
    fn readers_accept_exactly_the_three_strings() {
        let ok: R = serde_json::from_str(r#"{"x": 3, "y": -2}"#).unwrap();
        assert_eq!((ok.x, ok.y), (3.0, -2.0));
        for bad in [r#""NaN""#, r#""Infinity""#, r#""+inf""#, r#""INF""#, r#""""#, "null", "true", "[1]"] {
            let text = format!(r#"{{"x": {bad}, "y": 0}}"#);
            let err = serde_json::from_str::<R>(&text).unwrap_err().to_string();
            assert!(err.contains("a number or one of \"nan\", \"inf\", \"-inf\""), "{bad}: {err}");
            assert!(from_value(&serde_json::from_str(bad).unwrap()).is_none(), "{bad}");
        }
    }
}
