//! The JSON genome format (documented in `docs/genome.md`, version [`FORMAT_VERSION`]).
//!
//! ```json
//! {"format_version": 1,
//!  "controller": {"type": "sine"},
//!  "body": {"modules": [
//!     {"angle": 0, "children": [1, null, null], "sine": {"amplitude": 0.5, "phase": 0.1, "offset": 0.0}},
//!     {"angle": 90, "children": [null, null, null], "sine": {"amplitude": 0.2, "phase": -0.3, "offset": 0.4}}]}}
//! ```
//!
//! Modules are listed in depth-first pre-order (list position = DFS index) and name their
//! children by that index. Per-module controller data sits in the module object (`sine`,
//! `network` or `clone`); shared networks sit in `controller` (`clones` for copy, `network` for
//! centralized). Decoding rejects unknown fields; [`crate::validate`] then checks everything a
//! type cannot, and every error names the offending path, e.g. `body.modules[7].angle`.

use crate::body::{Angle, Body, Module, SLOTS};
use crate::controller::neat_genome::Network;
use crate::controller::sine::SineParams;
use crate::genome::{CloneIndex, Genome};
use crate::presets::ControllerKind;
use crate::validate::{self, ValidationError};
use serde::{Deserialize, Serialize};

mod print;

/// The genome format version this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// The top-level JSON object, as typed data: the genome document before validation. Other
/// encodings (the wire) build one and decode it with [`Genome::from_document`], so every rule
/// and every error path is the same whichever way a genome arrives, without printing JSON.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenomeJson {
    /// Must be [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The controller type and its shared networks.
    pub controller: ControllerJson,
    /// The module genes.
    pub body: BodyJson,
}

/// The `controller` object: its type and the networks shared by the whole body.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerJson {
    /// The controller type.
    #[serde(rename = "type")]
    pub kind: ControllerKind,
    /// Copy genomes: the two clones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clones: Option<Vec<Network>>,
    /// Centralized genomes: the central network.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<Network>,
}

/// The `body` object.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyJson {
    /// Module genes in depth-first pre-order.
    pub modules: Vec<ModuleJson>,
}

/// One module gene.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModuleJson {
    /// Rotation about the module's long axis.
    pub angle: Angle,
    /// DFS indices of the children in slots top, +x, −x (exactly three slots).
    pub children: Vec<Option<usize>>,
    /// Sine genomes: the module's parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sine: Option<SineParams>,
    /// Decentralized genomes: the module's own network.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<Network>,
    /// Copy genomes: the clone the module runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clone: Option<u64>,
}

/// A genome that could not be decoded or failed validation: every problem found, each with its
/// path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}", .errors.iter().map(ToString::to_string).collect::<Vec<_>>().join("\n"))]
pub struct GenomeError {
    /// The problems: decoding stops at its first; validation reports all it finds.
    pub errors: Vec<ValidationError>,
}

impl Genome {
    /// Decodes and validates a JSON genome.
    pub fn from_json(text: &str) -> Result<Genome, GenomeError> {
        let mut de = serde_json::Deserializer::from_str(text);
        let json: GenomeJson = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let path = e.path().to_string();
            GenomeError {
                errors: vec![ValidationError::new(
                    if path == "." { String::new() } else { path },
                    e.into_inner().to_string(),
                )],
            }
        })?;
        de.end().map_err(|e| GenomeError {
            errors: vec![ValidationError::new("", e.to_string())],
        })?;
        Genome::from_document(json)
    }

    /// Validates a typed document and builds the genome: [`Genome::from_json`] without the
    /// text, for decoders of other encodings (the wire).
    pub fn from_document(document: GenomeJson) -> Result<Genome, GenomeError> {
        let errors = validate::genome_json(&document);
        if !errors.is_empty() {
            return Err(GenomeError { errors });
        }
        Ok(from_valid_json(document))
    }

    /// Checks a genome built in memory (not decoded) against every rule of the format, e.g.
    /// after converting it from another representation.
    pub fn validate(&self) -> Result<(), GenomeError> {
        let document: GenomeJson =
            serde_json::from_str(&self.to_json()).expect("a genome prints a document");
        let errors = validate::genome_json(&document);
        if errors.is_empty() {
            Ok(())
        } else {
            Err(GenomeError { errors })
        }
    }

    /// The genome as compact JSON (one line).
    ///
    /// The master prints every child it breeds, so this is on its hot path: it is printed by
    /// hand from the genome itself (`format/print.rs`), into a buffer sized from the genome.
    /// The text is the one `GenomeJson` prints through serde, byte for byte.
    pub fn to_json(&self) -> String {
        let mut out = Vec::with_capacity(text_size_hint(self));
        print::genome(&mut out, self);
        String::from_utf8(out).expect("the printer writes UTF-8")
    }

    /// The genome's JSON form as a value, without printing it (for converters that walk it).
    pub fn to_json_value(&self) -> serde_json::Value {
        serde_json::to_value(view::of(self)).expect("genomes serialize")
    }

    /// The genome as indented JSON.
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(&view::of(self)).expect("genomes serialize")
    }
}

/// About the length of a genome's compact JSON, a little over for most genomes: the printing
/// buffer's first size. (A node prints in about 95 bytes, a connection in about 70, a module's own
/// fields in about 50; a sine module's parameters add about 80.)
fn text_size_hint(g: &Genome) -> usize {
    fn network(n: &Network) -> usize {
        32 + 100 * n.nodes.len() + 75 * n.connections.len()
    }
    let modules = g.module_count();
    128 + 56 * modules
        + match g {
            Genome::Sine { .. } => 84 * modules,
            Genome::Decentralized { body } => {
                body.modules().iter().map(|m| network(&m.local)).sum()
            }
            Genome::Copy { clones, .. } => clones.iter().map(network).sum(),
            Genome::Centralized { network: n, .. } => network(n),
        }
}

/// The JSON document borrowed from a genome: the same fields, names and order as [`GenomeJson`]
/// (a test reads what it prints as a `GenomeJson`, prints that and compares), for serializing
/// without copying the networks (indented, or as a value; the compact text is printed by hand,
/// and compared with this view's in `format/print.rs`).
mod view {
    use super::{Angle, Body, ControllerKind, FORMAT_VERSION, Genome, Network, SineParams};
    use serde::Serialize;

    #[derive(Serialize)]
    pub(super) struct GenomeView<'a> {
        format_version: u32,
        controller: ControllerView<'a>,
        body: BodyView<'a>,
    }

    #[derive(Serialize)]
    struct ControllerView<'a> {
        #[serde(rename = "type")]
        kind: ControllerKind,
        #[serde(skip_serializing_if = "Option::is_none")]
        clones: Option<&'a [Network; 2]>,
        #[serde(skip_serializing_if = "Option::is_none")]
        network: Option<&'a Network>,
    }

    #[derive(Serialize)]
    struct BodyView<'a> {
        modules: Vec<ModuleView<'a>>,
    }

    #[derive(Serialize)]
    struct ModuleView<'a> {
        angle: Angle,
        children: &'a [Option<usize>],
        #[serde(skip_serializing_if = "Option::is_none")]
        sine: Option<&'a SineParams>,
        #[serde(skip_serializing_if = "Option::is_none")]
        network: Option<&'a Network>,
        #[serde(skip_serializing_if = "Option::is_none")]
        clone: Option<u64>,
    }

    /// The body's modules, each with what `local` adds of its controller data.
    fn modules<'a, L>(
        body: &'a Body<L>,
        local: impl Fn(ModuleView<'a>, &'a L) -> ModuleView<'a>,
    ) -> Vec<ModuleView<'a>> {
        body.modules()
            .iter()
            .map(|m| {
                let bare = ModuleView {
                    angle: m.angle,
                    children: &m.children,
                    sine: None,
                    network: None,
                    clone: None,
                };
                local(bare, &m.local)
            })
            .collect()
    }

    pub(super) fn of(g: &Genome) -> GenomeView<'_> {
        let (modules, clones, network) = match g {
            Genome::Sine { body } => (
                modules(body, |v, sine| ModuleView {
                    sine: Some(sine),
                    ..v
                }),
                None,
                None,
            ),
            Genome::Decentralized { body } => (
                modules(body, |v, network| ModuleView {
                    network: Some(network),
                    ..v
                }),
                None,
                None,
            ),
            Genome::Copy { body, clones } => (
                modules(body, |v, &clone| ModuleView {
                    clone: Some(u64::from(clone)),
                    ..v
                }),
                Some(clones),
                None,
            ),
            Genome::Centralized { body, network } => {
                (modules(body, |v, ()| v), None, Some(network))
            }
        };
        GenomeView {
            format_version: FORMAT_VERSION,
            controller: ControllerView {
                kind: g.kind(),
                clones,
                network,
            },
            body: BodyView { modules },
        }
    }
}

/// Converts a validated document. Validation guarantees every unwrap below.
fn from_valid_json(json: GenomeJson) -> Genome {
    fn body<L>(modules: Vec<ModuleJson>, mut local: impl FnMut(ModuleJson) -> L) -> Body<L> {
        Body::from_modules_unchecked(
            modules
                .into_iter()
                .map(|m| {
                    let mut children = [None; SLOTS];
                    children.copy_from_slice(&m.children);
                    Module {
                        angle: m.angle,
                        children,
                        local: local(m),
                    }
                })
                .collect(),
        )
    }
    let modules = json.body.modules;
    let c = json.controller;
    match c.kind {
        ControllerKind::Sine => Genome::Sine {
            body: body(modules, |m| m.sine.expect("validated")),
        },
        ControllerKind::Decentralized => Genome::Decentralized {
            body: body(modules, |m| m.network.expect("validated")),
        },
        ControllerKind::Copy => {
            let [a, b]: [Network; 2] = c.clones.expect("validated").try_into().expect("validated");
            Genome::Copy {
                body: body(modules, |m| m.clone.expect("validated") as CloneIndex),
                clones: [a, b],
            }
        }
        ControllerKind::Centralized => Genome::Centralized {
            body: body(modules, |_| ()),
            network: c.network.expect("validated"),
        },
    }
}

/// Splits a text holding genomes into documents and decodes each with [`Genome::from_json`].
///
/// Accepted: one or more JSON documents one after another (pretty-printed or not), or JSON
/// lines. When the text is not a clean sequence of documents but some line is a complete JSON
/// object on its own, it is read as JSON lines: each non-empty line is one genome, and a bad line
/// does not affect the others. Otherwise the documents before the syntax error are decoded and
/// the error is reported as the last entry.
pub fn decode_documents(text: &str) -> Vec<Result<Genome, GenomeError>> {
    let mut stream = serde_json::Deserializer::from_str(text).into_iter::<serde::de::IgnoredAny>();
    let mut slices = Vec::new();
    let mut start = 0;
    let failure = loop {
        match stream.next() {
            None => break None,
            Some(Ok(_)) => {
                let end = stream.byte_offset();
                slices.push(&text[start..end]);
                start = end;
            }
            Some(Err(e)) => break Some(e),
        }
    };
    let Some(error) = failure else {
        return slices.into_iter().map(Genome::from_json).collect();
    };
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    // A complete object on one line (a pretty document has lines like `null` that parse too).
    let line_is_document = |l: &&str| {
        l.trim_start().starts_with('{') && serde_json::from_str::<serde::de::IgnoredAny>(l).is_ok()
    };
    if lines.iter().any(line_is_document) {
        return lines.into_iter().map(Genome::from_json).collect();
    }
    let mut out: Vec<_> = slices.into_iter().map(Genome::from_json).collect();
    out.push(Err(GenomeError {
        errors: vec![ValidationError::new("", format!("invalid JSON: {error}"))],
    }));
    out
}

#[cfg(test)]
mod tests {
    use crate::Genome;
    use crate::body::InitialBody;
    use crate::presets::ControllerKind;
    use crate::rng::{Rng, Stream};

    /// The printing buffer's size hint is within a factor of two of the text, for every
    /// controller. (That the text is the document's, byte for byte, is checked in
    /// `tests/format.rs` and by the golden genome files.)
    #[test]
    fn the_size_hint_is_near_the_text() {
        for kind in ControllerKind::ALL {
            for i in 0..20 {
                let g = Genome::random(
                    kind,
                    &InitialBody::default(),
                    &mut Rng::new(7, Stream::Initial { individual: i }),
                );
                let (text, hint) = (g.to_json(), super::text_size_hint(&g));
                assert!(
                    hint / 2 <= text.len() && text.len() <= hint * 2,
                    "{kind} genome {i}: {} bytes, hint {hint}",
                    text.len()
                );
            }
        }
    }
}
