//! Domain ↔ wire conversion: genomes, evaluation settings, jobs and results. The only place
//! where `modbots.v1` messages meet the domain types of `modbots-common`; every mapping
//! destructures its message or struct, so a field added on either side cannot be forgotten.
//!
//! A genome arriving on the wire is validated exactly as a JSON genome is (see [`genome`]), and a
//! result is checked against the genome it answers ([`modbots_common::Evaluation::check`]).

mod evaluation;
mod genome;
mod settings;

pub use evaluation::{
    Job, evaluation_from_proto, evaluation_to_proto, job_from_proto, job_to_proto,
};
pub use genome::{
    MAX_WIRE_GENES, MAX_WIRE_MODULES, WIRE_REVISION, genome_from_bytes, genome_from_proto,
    genome_to_bytes, genome_to_proto,
};
pub use settings::{settings_from_proto, settings_to_proto};

/// A wire message that does not convert, with the offending field.
#[derive(Debug, Clone, PartialEq)]
pub struct WireError {
    /// Path of the field.
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

impl std::fmt::Display for WireError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}", self.reason)
        } else {
            write!(f, "{}: {}", self.field, self.reason)
        }
    }
}

impl std::error::Error for WireError {}

pub(crate) fn err(field: impl Into<String>, reason: impl Into<String>) -> WireError {
    WireError {
        field: field.into(),
        reason: reason.into(),
    }
}
