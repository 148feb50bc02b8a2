//! Genomes on the wire. A genome arriving on the wire is converted to the JSON form and decoded
//! by [`Genome::from_json`], so every rule and every error message (with its path, e.g.
//! `body.modules[7].angle`) is the same whichever way a genome arrives.

use super::{WireError, err};
use crate::pb;
use modbots_common::controller::neat_genome::{Activation, Aggregation, Network};
use modbots_common::format::GenomeError;
use modbots_common::{ControllerKind, Genome};
use serde_json::{Value, json};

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
    let genes: usize = g
        .network
        .iter()
        .chain(&g.clones)
        .chain(g.modules.iter().filter_map(|m| m.network.as_ref()))
        .map(|n| n.nodes.len() + n.connections.len())
        .sum();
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

fn activation_name(v: i32, field: &str) -> Result<&'static str, WireError> {
    match pb::Activation::try_from(v) {
        Ok(pb::Activation::Sin) => Ok("sin"),
        Ok(pb::Activation::Tanh) => Ok("tanh"),
        Ok(pb::Activation::Sigmoid) => Ok("sigmoid"),
        _ => Err(err(
            field,
            format!("activation must be sin, tanh or sigmoid, got enum value {v}"),
        )),
    }
}

fn aggregation_name(v: i32, field: &str) -> Result<&'static str, WireError> {
    use pb::Aggregation as A;
    match A::try_from(v) {
        Ok(A::Sum) => Ok("sum"),
        Ok(A::Product) => Ok("product"),
        Ok(A::Min) => Ok("min"),
        Ok(A::Max) => Ok("max"),
        Ok(A::Mean) => Ok("mean"),
        Ok(A::Median) => Ok("median"),
        Ok(A::Maxabs) => Ok("maxabs"),
        _ => Err(err(field, format!("unknown aggregation enum value {v}"))),
    }
}

fn network_to_proto(n: &Network) -> pb::Network {
    pb::Network {
        nodes: n
            .nodes
            .iter()
            .map(|g| pb::NodeGene {
                key: g.key,
                bias: g.bias,
                response: g.response,
                activation: match g.activation {
                    Activation::Sin => pb::Activation::Sin,
                    Activation::Tanh => pb::Activation::Tanh,
                    Activation::Sigmoid => pb::Activation::Sigmoid,
                } as i32,
                aggregation: match g.aggregation {
                    Aggregation::Sum => pb::Aggregation::Sum,
                    Aggregation::Product => pb::Aggregation::Product,
                    Aggregation::Min => pb::Aggregation::Min,
                    Aggregation::Max => pb::Aggregation::Max,
                    Aggregation::Mean => pb::Aggregation::Mean,
                    Aggregation::Median => pb::Aggregation::Median,
                    Aggregation::Maxabs => pb::Aggregation::Maxabs,
                } as i32,
            })
            .collect(),
        connections: n
            .connections
            .iter()
            .map(|c| pb::ConnectionGene {
                source: c.source,
                target: c.target,
                weight: c.weight,
                enabled: c.enabled,
            })
            .collect(),
    }
}

fn network_json(n: &pb::Network, path: &str) -> Result<Value, WireError> {
    let nodes = n
        .nodes
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let at = format!("{path}.nodes[{i}]");
            Ok(json!({
                "key": g.key, "bias": g.bias, "response": g.response,
                "activation": activation_name(g.activation, &format!("{at}.activation"))?,
                "aggregation": aggregation_name(g.aggregation, &format!("{at}.aggregation"))?,
            }))
        })
        .collect::<Result<Vec<_>, WireError>>()?;
    let connections: Vec<Value> = n
        .connections
        .iter()
        .map(|c| json!({"source": c.source, "target": c.target, "weight": c.weight, "enabled": c.enabled}))
        .collect();
    Ok(json!({"nodes": nodes, "connections": connections}))
}

/// A genome as its wire message.
pub fn genome_to_proto(g: &Genome) -> pb::Genome {
    // The JSON form is the reference layout; walk it once rather than each variant.
    let v: Value = g.to_json_value();
    let net = |v: &Value| -> pb::Network {
        let n: Network = serde_json::from_value(v.clone()).expect("network JSON");
        network_to_proto(&n)
    };
    let modules = v["body"]["modules"]
        .as_array()
        .expect("modules")
        .iter()
        .map(|m| pb::Module {
            angle: m["angle"].as_u64().expect("angle") as u32,
            children: m["children"]
                .as_array()
                .expect("children")
                .iter()
                .map(|c| pb::ChildSlot {
                    child: c.as_u64().map(|c| c as u32),
                })
                .collect(),
            sine: m.get("sine").map(|s| pb::SineParams {
                amplitude: s["amplitude"].as_f64().expect("amplitude"),
                phase: s["phase"].as_f64().expect("phase"),
                offset: s["offset"].as_f64().expect("offset"),
            }),
            network: m.get("network").map(net),
            clone: m.get("clone").and_then(Value::as_u64).map(|c| c as u32),
        })
        .collect();
    let c = &v["controller"];
    pb::Genome {
        format_version: v["format_version"].as_u64().expect("version") as u32,
        controller: kind_to_proto(g.kind()) as i32,
        modules,
        clones: c
            .get("clones")
            .and_then(Value::as_array)
            .map(|a| a.iter().map(net).collect())
            .unwrap_or_default(),
        network: c.get("network").map(net),
    }
}

/// A genome from its wire message, validated as a JSON genome is.
pub fn genome_from_proto(g: &pb::Genome) -> Result<Genome, WireError> {
    check_size(g)?;
    let kind = match pb::ControllerType::try_from(g.controller) {
        Ok(pb::ControllerType::Sine) => "sine",
        Ok(pb::ControllerType::Centralized) => "centralized",
        Ok(pb::ControllerType::Decentralized) => "decentralized",
        Ok(pb::ControllerType::Copy) => "copy",
        _ => {
            return Err(err(
                "controller",
                format!("unknown or unspecified controller type {}", g.controller),
            ));
        }
    };
    let mut controller = json!({"type": kind});
    if !g.clones.is_empty() {
        let clones = g
            .clones
            .iter()
            .enumerate()
            .map(|(i, n)| network_json(n, &format!("controller.clones[{i}]")))
            .collect::<Result<Vec<_>, _>>()?;
        controller["clones"] = Value::Array(clones);
    }
    if let Some(n) = &g.network {
        controller["network"] = network_json(n, "controller.network")?;
    }
    let mut modules = Vec::with_capacity(g.modules.len());
    for (i, m) in g.modules.iter().enumerate() {
        let mut o = json!({
            "angle": m.angle,
            "children": m.children.iter().map(|c| c.child.map_or(Value::Null, |c| json!(c))).collect::<Vec<_>>(),
        });
        if let Some(s) = &m.sine {
            o["sine"] = json!({"amplitude": s.amplitude, "phase": s.phase, "offset": s.offset});
        }
        if let Some(n) = &m.network {
            o["network"] = network_json(n, &format!("body.modules[{i}].network"))?;
        }
        if let Some(c) = m.clone {
            o["clone"] = json!(c);
        }
        modules.push(o);
    }
    let v = json!({"format_version": g.format_version, "controller": controller, "body": {"modules": modules}});
    // Non-finite numbers cannot be JSON: serde_json writes them as null, which decoding then
    // reports at their path.
    Genome::from_json(&v.to_string()).map_err(|e: GenomeError| {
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
        net.connections = vec![pb::ConnectionGene::default(); MAX_WIRE_GENES + 1];
        let e = genome_from_proto(&dense).unwrap_err().to_string();
        assert!(e.contains("at most 1000000"), "{e}");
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
        wire.clones[1].nodes[0].activation = 99;
        assert_eq!(
            genome_from_proto(&wire).unwrap_err().field,
            "controller.clones[1].nodes[0].activation"
        );
        let mut wire = genome_to_proto(&g);
        wire.clones[0].connections[0].weight = f64::NAN;
        assert!(
            genome_from_proto(&wire)
                .unwrap_err()
                .to_string()
                .contains("weight")
        );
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
