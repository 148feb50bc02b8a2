//! Floats as the project's CSV files write them: Rust's `{:?}` form, the shortest text that
//! reads back to the same bits (`22.0`, `0.1`, `1e-7`), and an empty field for none. For
//! `#[serde(serialize_with = ...)]` on the rows of the `csv` crate's writers, so the tables of
//! `modbots export`, `modbots report` and the episode trace keep the same text.

use serde::Serializer;

/// A float at full precision.
pub fn full<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&format!("{v:?}"))
}

/// An optional float at full precision; none is an empty field.
pub fn full_opt<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => full(v, s),
        None => s.serialize_str(""),
    }
}
