//! Genomes on the wire. A genome arriving on the wire is converted field by field into the
//! typed genome document and decoded by [`Genome::from_document`], the same validation that
//! [`Genome::from_json`] applies, so every rule and every error message (with its path, e.g.
//! `body.modules[7].angle`) is the same whichever way a genome arrives. A genome going out is
//! read from the domain genome directly. No JSON is printed or parsed either way, and no path
//! is formatted unless a value is refused: conversion is a large part of a job's cost at the
//! master and at a worker (`modbots bench-scheduler` reports it).

use super::{WireError, err};
use crate::network::{Column, Scalar};
use crate::pb;
use modbots_common::body::{Angle, Body, Module};
use modbots_common::controller::neat_genome::{
    Activation, Aggregation, ConnectionGene, Network, NodeGene,
};
use modbots_common::controller::sine::SineParams;
use modbots_common::format::{
    BodyJson, ControllerJson, FORMAT_VERSION, GenomeError, GenomeJson, ModuleJson,
};
use modbots_common::{ControllerKind, Genome};

/// The revision of the genome's wire form, which a worker reports in `InfoResponse`: 2 since
/// networks travel as columns. A worker of another revision would read this master's networks
/// (or send it results for networks it read) differently, so the master refuses it.
pub const WIRE_REVISION: u32 = 2;

/// The most modules a genome on the wire may have: twenty times what evolution can grow
/// (`MAX_MODULES`), so a hand-made body still passes and an absurd one is refused before any
/// work.
pub const MAX_WIRE_MODULES: usize = 1_000;
/// The most node and connection genes over all of a genome's networks.
pub const MAX_WIRE_GENES: usize = 1_000_000;

/// Refuses genomes too large to be meant.
fn check_size(g: &pb::Genome) -> Result<(), WireError> {
    if g.modules.len() > MAX_WIRE_MODULES {
        return Err(err(
            "body.modules",
            format!(
                "{} modules; at most {MAX_WIRE_MODULES} are accepted",
                g.modules.len()
            ),
        ));
    }
    let networks = || {
        g.network
            .iter()
            .chain(&g.clones)
            .chain(g.modules.iter().filter_map(|m| m.network.as_ref()))
    };
    // Counting a varint column's values reads all its bytes: only done when the byte lengths
    // do not already keep the genome within the limit.
    if networks().map(network_genes_bound).sum::<usize>() <= MAX_WIRE_GENES {
        return Ok(());
    }
    let genes: usize = networks().map(network_genes).sum();
    if genes > MAX_WIRE_GENES {
        return Err(err(
            "networks",
            format!("{genes} node and connection genes; at most {MAX_WIRE_GENES} are accepted"),
        ));
    }
    Ok(())
}

fn kind_to_proto(k: ControllerKind) -> pb::ControllerType {
    match k {
        ControllerKind::Sine => pb::ControllerType::Sine,
        ControllerKind::Centralized => pb::ControllerType::Centralized,
        ControllerKind::Decentralized => pb::ControllerType::Decentralized,
        ControllerKind::Copy => pb::ControllerType::Copy,
    }
}

fn kind_from_proto(v: i32) -> Result<ControllerKind, WireError> {
    match pb::ControllerType::try_from(v) {
        Ok(pb::ControllerType::Sine) => Ok(ControllerKind::Sine),
        Ok(pb::ControllerType::Centralized) => Ok(ControllerKind::Centralized),
        Ok(pb::ControllerType::Decentralized) => Ok(ControllerKind::Decentralized),
        Ok(pb::ControllerType::Copy) => Ok(ControllerKind::Copy),
        _ => Err(err(
            "controller",
            format!("unknown or unspecified controller type {v}"),
        )),
    }
}

fn activation_to_proto(a: Activation) -> pb::Activation {
    match a {
        Activation::Sin => pb::Activation::Sin,
        Activation::Tanh => pb::Activation::Tanh,
        Activation::Sigmoid => pb::Activation::Sigmoid,
    }
}

/// `field` names the field only when the value is refused.
fn activation_from_proto(v: i32, field: impl FnOnce() -> String) -> Result<Activation, WireError> {
    match pb::Activation::try_from(v) {
        Ok(pb::Activation::Sin) => Ok(Activation::Sin),
        Ok(pb::Activation::Tanh) => Ok(Activation::Tanh),
        Ok(pb::Activation::Sigmoid) => Ok(Activation::Sigmoid),
        _ => Err(err(
            field(),
            format!("activation must be sin, tanh or sigmoid, got enum value {v}"),
        )),
    }
}

fn aggregation_to_proto(a: Aggregation) -> pb::Aggregation {
    use pb::Aggregation as A;
    match a {
        Aggregation::Sum => A::Sum,
        Aggregation::Product => A::Product,
        Aggregation::Min => A::Min,
        Aggregation::Max => A::Max,
        Aggregation::Mean => A::Mean,
        Aggregation::Median => A::Median,
        Aggregation::Maxabs => A::Maxabs,
    }
}

/// `field` names the field only when the value is refused.
fn aggregation_from_proto(
    v: i32,
    field: impl FnOnce() -> String,
) -> Result<Aggregation, WireError> {
    use pb::Aggregation as A;
    match A::try_from(v) {
        Ok(A::Sum) => Ok(Aggregation::Sum),
        Ok(A::Product) => Ok(Aggregation::Product),
        Ok(A::Min) => Ok(Aggregation::Min),
        Ok(A::Max) => Ok(Aggregation::Max),
        Ok(A::Mean) => Ok(Aggregation::Mean),
        Ok(A::Median) => Ok(Aggregation::Median),
        Ok(A::Maxabs) => Ok(Aggregation::Maxabs),
        _ => Err(err(field(), format!("unknown aggregation enum value {v}"))),
    }
}

/// A network as its columns (`genome.proto`), genes in the document's order, each column
/// written once as its packed bytes (`crate::network`).
fn network_to_proto(n: &Network) -> pb::Network {
    let Network { nodes, connections } = n;
    let (n, c) = (nodes.len(), connections.len());
    let mut wire = pb::Network {
        node_keys: Column::with_capacity(n),
        biases: Column::with_capacity(n),
        responses: Column::with_capacity(n),
        activations: Column::with_capacity(n),
        aggregations: Column::with_capacity(n),
        sources: Column::with_capacity(c),
        targets: Column::with_capacity(c),
        weights: Column::with_capacity(c),
        enabled: Column::with_capacity(c),
    };
    for g in nodes {
        let NodeGene {
            key,
            bias,
            response,
            activation,
            aggregation,
        } = *g;
        wire.node_keys.push(key);
        wire.biases.push(bias);
        wire.responses.push(response);
        wire.activations
            .push(activation_to_proto(activation) as i32);
        wire.aggregations
            .push(aggregation_to_proto(aggregation) as i32);
    }
    for c in connections {
        let ConnectionGene {
            source,
            target,
            weight,
            enabled,
        } = *c;
        wire.sources.push(source);
        wire.targets.push(target);
        wire.weights.push(weight);
        wire.enabled.push(enabled);
    }
    wire
}

/// The number of genes in a table of columns, which must be equally long: the first column's
/// length, or an error naming the first column that differs from it.
fn table_len(
    columns: &[(&str, usize)],
    genes: &str,
    path: impl Fn() -> String,
) -> Result<usize, WireError> {
    let (first, n) = columns[0];
    match columns.iter().find(|&&(_, len)| len != n) {
        None => Ok(n),
        Some(&(name, len)) => Err(err(
            format!("{}.{name}", path()),
            format!(
                "{len} values for {n} {genes} (the length of `{first}`): every column of a table has one value per gene"
            ),
        )),
    }
}

/// The most genes any column of a network claims: what the size limit counts.
fn network_genes(n: &pb::Network) -> usize {
    let (nodes, connections) = n.lengths();
    let longest = |columns: &[(&str, usize)]| columns.iter().map(|c| c.1).max().unwrap_or(0);
    longest(&nodes) + longest(&connections)
}

/// A bound on [`network_genes`] that reads no values: no column holds more values than bytes.
fn network_genes_bound(n: &pb::Network) -> usize {
    let (nodes, connections) = n.byte_lengths();
    nodes.into_iter().max().unwrap_or(0) + connections.into_iter().max().unwrap_or(0)
}

/// A column's values, or an error naming it and what is wrong with its bytes.
fn column_values<S: Scalar>(
    column: &Column<S>,
    name: &str,
    path: &impl Fn() -> String,
) -> Result<Vec<S::Value>, WireError> {
    column
        .to_vec()
        .map_err(|e| err(format!("{}.{name}", path()), e.to_string()))
}

/// A wire network as the document's; column lengths, their bytes and enum values are checked
/// here (the things a document cannot get wrong), everything else by validation. Errors name a
/// gene by its JSON path (`nodes[3].activation`), a malformed column by its field. `path` names
/// the network, and is only called for an error: a valid genome formats no path.
fn network_from_proto(n: &pb::Network, path: impl Fn() -> String) -> Result<Network, WireError> {
    let pb::Network {
        node_keys,
        biases,
        responses,
        activations,
        aggregations,
        sources,
        targets,
        weights,
        enabled,
    } = n;
    // Each column is read in one pass, and then a table's columns must be equally long.
    let [n0, n1, n2, n3, n4, c0, c1, c2, c3] = pb::Network::FIELD_NAMES;
    let keys = column_values(node_keys, n0, &path)?;
    let biases = column_values(biases, n1, &path)?;
    let responses = column_values(responses, n2, &path)?;
    let activations = column_values(activations, n3, &path)?;
    let aggregations = column_values(aggregations, n4, &path)?;
    let sources = column_values(sources, c0, &path)?;
    let targets = column_values(targets, c1, &path)?;
    let weights = column_values(weights, c2, &path)?;
    let enabled = column_values(enabled, c3, &path)?;
    table_len(
        &[
            (n0, keys.len()),
            (n1, biases.len()),
            (n2, responses.len()),
            (n3, activations.len()),
            (n4, aggregations.len()),
        ],
        "nodes",
        &path,
    )?;
    table_len(
        &[
            (c0, sources.len()),
            (c1, targets.len()),
            (c2, weights.len()),
            (c3, enabled.len()),
        ],
        "connections",
        &path,
    )?;
    let nodes = (keys.into_iter().zip(biases).zip(responses))
        .zip(activations.into_iter().zip(aggregations))
        .enumerate()
        .map(
            |(i, (((key, bias), response), (activation, aggregation)))| {
                Ok(NodeGene {
                    key,
                    bias,
                    response,
                    activation: activation_from_proto(activation, || {
                        format!("{}.nodes[{i}].activation", path())
                    })?,
                    aggregation: aggregation_from_proto(aggregation, || {
                        format!("{}.nodes[{i}].aggregation", path())
                    })?,
                })
            },
        )
        .collect::<Result<Vec<_>, WireError>>()?;
    let connections = (sources.into_iter().zip(targets))
        .zip(weights.into_iter().zip(enabled))
        .map(|((source, target), (weight, enabled))| ConnectionGene {
            source,
            target,
            weight,
            enabled,
        })
        .collect();
    Ok(Network { nodes, connections })
}

fn sine_to_proto(s: &SineParams) -> pb::SineParams {
    let SineParams {
        amplitude,
        phase,
        offset,
    } = *s;
    pb::SineParams {
        amplitude,
        phase,
        offset,
    }
}

/// A body's modules on the wire, each with what `local` puts in it from the module's payload.
fn modules_to_proto<L>(body: &Body<L>, local: impl Fn(&L, &mut pb::Module)) -> Vec<pb::Module> {
    body.modules()
        .iter()
        .map(|m| {
            let Module {
                angle,
                children,
                local: payload,
            } = m;
            let mut module = pb::Module {
                angle: u32::from(angle.degrees()),
                children: children
                    .iter()
                    .map(|c| pb::ChildSlot {
                        child: c.map(|c| c as u32),
                    })
                    .collect(),
                sine: None,
                network: None,
                clone: None,
            };
            local(payload, &mut module);
            module
        })
        .collect()
}

fn module_from_proto(i: usize, m: &pb::Module) -> Result<ModuleJson, WireError> {
    let pb::Module {
        angle,
        children,
        sine,
        network,
        clone,
    } = m;
    let angle = u16::try_from(*angle)
        .ok()
        .and_then(Angle::from_degrees)
        .ok_or_else(|| {
            err(
                format!("body.modules[{i}].angle"),
                format!("angle must be 0, 90, 180 or 270 degrees, got {angle}"),
            )
        })?;
    Ok(ModuleJson {
        angle,
        children: children
            .iter()
            .map(|c| c.child.map(|c| c as usize))
            .collect(),
        sine: sine.as_ref().map(|s| {
            let pb::SineParams {
                amplitude,
                phase,
                offset,
            } = *s;
            SineParams {
                amplitude,
                phase,
                offset,
            }
        }),
        network: network
            .as_ref()
            .map(|n| network_from_proto(n, || format!("body.modules[{i}].network")))
            .transpose()?,
        clone: clone.map(u64::from),
    })
}

/// A genome as its wire message, read from the genome itself: nothing is copied on the way
/// but into the message.
pub fn genome_to_proto(g: &Genome) -> pb::Genome {
    let (modules, clones, network) = match g {
        Genome::Sine { body } => (
            modules_to_proto(body, |s, m| m.sine = Some(sine_to_proto(s))),
            Vec::new(),
            None,
        ),
        Genome::Decentralized { body } => (
            modules_to_proto(body, |n, m| m.network = Some(network_to_proto(n))),
            Vec::new(),
            None,
        ),
        Genome::Copy { body, clones } => (
            modules_to_proto(body, |&c, m| m.clone = Some(u32::from(c))),
            clones.iter().map(network_to_proto).collect(),
            None,
        ),
        Genome::Centralized { body, network } => (
            modules_to_proto(body, |(), _| {}),
            Vec::new(),
            Some(network_to_proto(network)),
        ),
    };
    pb::Genome {
        format_version: FORMAT_VERSION,
        controller: kind_to_proto(g.kind()) as i32,
        modules,
        clones,
        network,
    }
}

/// A genome as the bytes of its wire message (`modbots.v1.Genome`). The master's run store
/// keeps genomes so since its schema version 3: for a centralized genome about a sixth of its
/// JSON text, which is hashed and compressed in that much less time and needs no printing
/// (`docs/store.md`). The bytes are a function of the genome: equal genomes, equal bytes.
pub fn genome_to_bytes(g: &Genome) -> Vec<u8> {
    prost::Message::encode_to_vec(&genome_to_proto(g))
}

/// A genome from the bytes of its wire message, validated as on the wire.
pub fn genome_from_bytes(bytes: &[u8]) -> Result<Genome, WireError> {
    let message = <pb::Genome as prost::Message>::decode(bytes)
        .map_err(|e| err("", format!("not a modbots.v1.Genome message: {e}")))?;
    genome_from_proto(&message)
}

/// A genome from its wire message, validated as a JSON genome is.
pub fn genome_from_proto(g: &pb::Genome) -> Result<Genome, WireError> {
    check_size(g)?;
    let pb::Genome {
        format_version,
        controller,
        modules,
        clones,
        network,
    } = g;
    let kind = kind_from_proto(*controller)?;
    // An empty list is an absent field in protobuf, as `clones` absent in JSON.
    let clones = if clones.is_empty() {
        None
    } else {
        Some(
            clones
                .iter()
                .enumerate()
                .map(|(i, n)| network_from_proto(n, || format!("controller.clones[{i}]")))
                .collect::<Result<Vec<_>, _>>()?,
        )
    };
    let network = network
        .as_ref()
        .map(|n| network_from_proto(n, || "controller.network".into()))
        .transpose()?;
    let modules = modules
        .iter()
        .enumerate()
        .map(|(i, m)| module_from_proto(i, m))
        .collect::<Result<Vec<_>, _>>()?;
    let document = GenomeJson {
        format_version: *format_version,
        controller: ControllerJson {
            kind,
            clones,
            network,
        },
        body: BodyJson { modules },
    };
    Genome::from_document(document).map_err(|e: GenomeError| {
        let first = e.errors.first().cloned();
        match first {
            Some(f) if e.errors.len() == 1 => err(f.path, f.reason),
            _ => err("", e.to_string().replace('\n', "; ")),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convert::{settings_from_proto, settings_to_proto};
    use modbots_common::EvalSettings;
    use modbots_common::body::InitialBody;
    use modbots_common::controller::ctrnn::CtrnnUpdate;
    use modbots_common::rng::{Rng, Stream};

    #[test]
    fn genomes_and_settings_round_trip_through_the_wire() {
        for kind in ControllerKind::ALL {
            for i in 0..10 {
                let g = Genome::random(
                    kind,
                    &InitialBody::default(),
                    &mut Rng::new(8, Stream::Initial { individual: i }),
                );
                let wire = genome_to_proto(&g);
                assert_eq!(genome_from_proto(&wire).unwrap(), g);
                let bytes = genome_to_bytes(&g);
                assert_eq!(genome_from_bytes(&bytes).unwrap(), g);
                assert_eq!(genome_to_bytes(&genome_from_bytes(&bytes).unwrap()), bytes);
            }
        }
        let s = EvalSettings {
            controller_steps: 37,
            ctrnn_update: CtrnnUpdate::Corrected,
            ..EvalSettings::default()
        };
        assert_eq!(settings_from_proto(&settings_to_proto(&s)).unwrap(), s);
    }

    #[test]
    fn absurdly_large_genomes_are_refused_before_any_work() {
        let g = Genome::random(
            ControllerKind::Decentralized,
            &InitialBody::default(),
            &mut Rng::new(3, Stream::Initial { individual: 0 }),
        );
        let wire = genome_to_proto(&g);
        let mut big = wire.clone();
        // (`Clone::clone`: prost gives `Module` a `clone()` accessor for its `clone` field.)
        big.modules = vec![Clone::clone(&wire.modules[0]); MAX_WIRE_MODULES + 1];
        let e = genome_from_proto(&big).unwrap_err().to_string();
        assert!(
            e.contains("body.modules") && e.contains("at most 1000"),
            "{e}"
        );
        let mut dense = wire.clone();
        let net = dense
            .modules
            .iter_mut()
            .find_map(|m| m.network.as_mut())
            .expect("a decentralized genome has networks");
        net.weights = vec![0.0; MAX_WIRE_GENES + 1].into_iter().collect();
        let e = genome_from_proto(&dense).unwrap_err().to_string();
        assert!(e.contains("at most 1000000"), "{e}");
    }

    /// Changes a column's values.
    fn edit<S: Scalar>(column: &mut Column<S>, f: impl FnOnce(&mut Vec<S::Value>)) {
        let mut values = column.to_vec().unwrap();
        f(&mut values);
        *column = values.into_iter().collect();
    }

    #[test]
    fn bad_wire_messages_name_the_field() {
        let g = Genome::random(
            ControllerKind::Copy,
            &InitialBody::default(),
            &mut Rng::new(1, Stream::Initial { individual: 0 }),
        );
        let mut wire = genome_to_proto(&g);
        wire.modules[0].angle = 45;
        assert_eq!(
            genome_from_proto(&wire).unwrap_err().field,
            "body.modules[0].angle"
        );
        let mut wire = genome_to_proto(&g);
        wire.controller = 0;
        assert_eq!(genome_from_proto(&wire).unwrap_err().field, "controller");
        let mut wire = genome_to_proto(&g);
        edit(&mut wire.clones[1].activations, |a| a[0] = 99);
        assert_eq!(
            genome_from_proto(&wire).unwrap_err().field,
            "controller.clones[1].nodes[0].activation"
        );
        let mut wire = genome_to_proto(&g);
        edit(&mut wire.clones[0].weights, |w| w[0] = f64::NAN);
        assert!(
            genome_from_proto(&wire)
                .unwrap_err()
                .to_string()
                .contains("weight")
        );
        // Columns of one table that differ in length: the first that differs is named.
        let mut wire = genome_to_proto(&g);
        edit(&mut wire.clones[1].responses, |r| {
            r.pop();
        });
        let e = genome_from_proto(&wire).unwrap_err();
        assert_eq!(e.field, "controller.clones[1].responses");
        assert!(
            e.reason.contains("values for") && e.reason.contains("`node_keys`"),
            "{e}"
        );
        let mut wire = genome_to_proto(&g);
        wire.clones[0].enabled.push(true);
        assert_eq!(
            genome_from_proto(&wire).unwrap_err().field,
            "controller.clones[0].enabled"
        );
        // Malformed packed bytes: the column is named, and what is wrong with it.
        let mut wire = genome_to_proto(&g);
        let mut bytes = wire.clones[1].weights.as_bytes().to_vec();
        bytes.pop();
        wire.clones[1].weights = Column::from_bytes(bytes);
        let e = genome_from_proto(&wire).unwrap_err();
        assert_eq!(e.field, "controller.clones[1].weights");
        assert!(e.reason.contains("end inside a value"), "{e}");
        let mut wire = genome_to_proto(&g);
        let mut bytes = wire.clones[0].sources.as_bytes().to_vec();
        bytes.extend([0x80, 0x80]);
        wire.clones[0].sources = Column::from_bytes(bytes);
        let e = genome_from_proto(&wire).unwrap_err();
        assert_eq!(e.field, "controller.clones[0].sources");
        let mut wire = genome_to_proto(&g);
        let mut bytes = wire.clones[0].node_keys.as_bytes().to_vec();
        // The first key (0, one byte) as eleven bytes.
        bytes.splice(0..1, [0xff; 10].into_iter().chain([0x00]));
        wire.clones[0].node_keys = Column::from_bytes(bytes);
        let e = genome_from_proto(&wire).unwrap_err();
        assert_eq!(e.field, "controller.clones[0].node_keys");
        assert!(e.reason.contains("longer than 64 bits"), "{e}");
        let mut s = settings_to_proto(&EvalSettings::default());
        s.physics_step = 0.0;
        assert!(
            settings_from_proto(&s)
                .unwrap_err()
                .to_string()
                .contains("physics_step")
        );
        s = settings_to_proto(&EvalSettings::default());
        s.ctrnn_update = "fast".into();
        assert_eq!(
            settings_from_proto(&s).unwrap_err().field,
            "settings.ctrnn_update"
        );
    }
}
