//! A genome's compact JSON, printed by hand.
//!
//! The master prints every child it breeds (the run store keeps the text, and the fitness
//! cache and the store key on its hash), so printing is on its hot path: through serde it was
//! a sixth of the master's CPU in `modbots bench-cluster` (docs/campaign.md), most of it
//! spent checking the field names of every gene for characters to escape. Here the names are
//! written as they are, and numbers exactly as serde_json writes them (its own formatter, and
//! `null` for a float that is not finite), so the text is the one serde prints from the
//! document, byte for byte (tested below, by `tests/format.rs` and by the golden genome files).

use super::FORMAT_VERSION;
use crate::body::{Body, Module};
use crate::controller::neat_genome::{Activation, Aggregation, ConnectionGene, Network, NodeGene};
use crate::controller::sine::SineParams;
use crate::genome::Genome;
use crate::presets::ControllerKind;
use serde_json::ser::{CompactFormatter, Formatter};

/// Appends `g`'s compact JSON to `out`.
pub(super) fn genome(out: &mut Vec<u8>, g: &Genome) {
    let o = &mut Out(out);
    o.raw("{\"format_version\":");
    o.u64(u64::from(FORMAT_VERSION));
    o.raw(",\"controller\":{\"type\":\"");
    o.raw(kind_name(g.kind()));
    o.raw("\"");
    match g {
        Genome::Copy { clones, .. } => {
            o.raw(",\"clones\":[");
            network(o, &clones[0]);
            o.raw(",");
            network(o, &clones[1]);
            o.raw("]");
        }
        Genome::Centralized { network: n, .. } => {
            o.raw(",\"network\":");
            network(o, n);
        }
        Genome::Sine { .. } | Genome::Decentralized { .. } => {}
    }
    o.raw("},\"body\":{\"modules\":[");
    match g {
        Genome::Sine { body } => modules(o, body, |o, s| {
            o.raw(",\"sine\":");
            sine(o, s);
        }),
        Genome::Decentralized { body } => modules(o, body, |o, n| {
            o.raw(",\"network\":");
            network(o, n);
        }),
        Genome::Copy { body, .. } => modules(o, body, |o, &c| {
            o.raw(",\"clone\":");
            o.u64(u64::from(c));
        }),
        Genome::Centralized { body, .. } => modules(o, body, |_, ()| {}),
    }
    o.raw("]}}");
}

/// The output, with serde_json's way of writing each kind of value.
struct Out<'a>(&'a mut Vec<u8>);

impl Out<'_> {
    fn raw(&mut self, text: &str) {
        self.0.extend_from_slice(text.as_bytes());
    }

    fn f64(&mut self, v: f64) {
        if v.is_finite() {
            CompactFormatter
                .write_f64(self.0, v)
                .expect("a Vec takes every write");
        } else {
            // As serde_json's serializer: NaN and the infinities print as null.
            self.raw("null");
        }
    }

    fn i64(&mut self, v: i64) {
        CompactFormatter
            .write_i64(self.0, v)
            .expect("a Vec takes every write");
    }

    fn u64(&mut self, v: u64) {
        CompactFormatter
            .write_u64(self.0, v)
            .expect("a Vec takes every write");
    }

    fn bool(&mut self, v: bool) {
        self.raw(if v { "true" } else { "false" });
    }

    /// `items` as a JSON array, each printed by `item`.
    fn list<T>(&mut self, items: &[T], mut item: impl FnMut(&mut Self, &T)) {
        self.raw("[");
        for (i, x) in items.iter().enumerate() {
            if i > 0 {
                self.raw(",");
            }
            item(self, x);
        }
        self.raw("]");
    }
}

/// The body's modules, each followed by what `local` prints of its controller data.
fn modules<L>(o: &mut Out<'_>, body: &Body<L>, mut local: impl FnMut(&mut Out<'_>, &L)) {
    for (i, m) in body.modules().iter().enumerate() {
        let Module {
            angle,
            children,
            local: payload,
        } = m;
        if i > 0 {
            o.raw(",");
        }
        o.raw("{\"angle\":");
        o.u64(u64::from(angle.degrees()));
        o.raw(",\"children\":");
        o.list(children, |o, c| match c {
            Some(c) => o.u64(*c as u64),
            None => o.raw("null"),
        });
        local(o, payload);
        o.raw("}");
    }
}

fn sine(o: &mut Out<'_>, s: &SineParams) {
    let SineParams {
        amplitude,
        phase,
        offset,
    } = *s;
    o.raw("{\"amplitude\":");
    o.f64(amplitude);
    o.raw(",\"phase\":");
    o.f64(phase);
    o.raw(",\"offset\":");
    o.f64(offset);
    o.raw("}");
}

fn network(o: &mut Out<'_>, n: &Network) {
    let Network { nodes, connections } = n;
    o.raw("{\"nodes\":");
    o.list(nodes, |o, g| {
        let NodeGene {
            key,
            bias,
            response,
            activation,
            aggregation,
        } = *g;
        o.raw("{\"key\":");
        o.i64(key);
        o.raw(",\"bias\":");
        o.f64(bias);
        o.raw(",\"response\":");
        o.f64(response);
        o.raw(",\"activation\":\"");
        o.raw(activation_name(activation));
        o.raw("\",\"aggregation\":\"");
        o.raw(aggregation_name(aggregation));
        o.raw("\"}");
    });
    o.raw(",\"connections\":");
    o.list(connections, |o, c| {
        let ConnectionGene {
            source,
            target,
            weight,
            enabled,
        } = *c;
        o.raw("{\"source\":");
        o.i64(source);
        o.raw(",\"target\":");
        o.i64(target);
        o.raw(",\"weight\":");
        o.f64(weight);
        o.raw(",\"enabled\":");
        o.bool(enabled);
        o.raw("}");
    });
    o.raw("}");
}

/// The names serde gives the enums (`rename_all = "lowercase"`); the test below compares them.
fn kind_name(k: ControllerKind) -> &'static str {
    match k {
        ControllerKind::Sine => "sine",
        ControllerKind::Centralized => "centralized",
        ControllerKind::Decentralized => "decentralized",
        ControllerKind::Copy => "copy",
    }
}

fn activation_name(a: Activation) -> &'static str {
    match a {
        Activation::Sin => "sin",
        Activation::Tanh => "tanh",
        Activation::Sigmoid => "sigmoid",
    }
}

fn aggregation_name(a: Aggregation) -> &'static str {
    match a {
        Aggregation::Sum => "sum",
        Aggregation::Product => "product",
        Aggregation::Min => "min",
        Aggregation::Max => "max",
        Aggregation::Mean => "mean",
        Aggregation::Median => "median",
        Aggregation::Maxabs => "maxabs",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::InitialBody;
    use crate::mutation::mutate;
    use crate::presets::MutationRates;
    use crate::rng::{Rng, Stream};

    fn printed(g: &Genome) -> String {
        let mut out = Vec::new();
        genome(&mut out, g);
        String::from_utf8(out).unwrap()
    }

    fn through_serde(g: &Genome) -> String {
        serde_json::to_string(&super::super::view::of(g)).unwrap()
    }

    /// Random and mutated genomes of every controller print as serde prints them, and so do
    /// values a document cannot hold (NaN and the infinities print as null), every activation
    /// and every aggregation.
    #[test]
    fn the_hand_printed_text_is_serde_s() {
        for kind in ControllerKind::ALL {
            for i in 0..12 {
                let mut g = Genome::random(
                    kind,
                    &InitialBody::default(),
                    &mut Rng::new(5, Stream::Initial { individual: i }),
                );
                for generation in 0..4 {
                    let mut rng = Rng::new(
                        5,
                        Stream::Mutation {
                            generation,
                            individual: i,
                        },
                    );
                    mutate(&mut g, &MutationRates::paper(kind), &mut rng);
                    assert_eq!(printed(&g), through_serde(&g), "{kind} genome {i}");
                }
            }
        }
        let mut g = Genome::random(
            ControllerKind::Centralized,
            &InitialBody::default(),
            &mut Rng::new(5, Stream::Initial { individual: 0 }),
        );
        let Genome::Centralized { network, .. } = &mut g else {
            unreachable!("a centralized genome")
        };
        let odd = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -0.0,
            1e300,
            5e-324,
        ];
        for (c, v) in network.connections.iter_mut().zip(odd) {
            c.weight = v;
        }
        for (n, (a, g)) in network.nodes.iter_mut().zip(
            Activation::ALL
                .iter()
                .cycle()
                .zip(Aggregation::ALL.iter().cycle()),
        ) {
            n.activation = *a;
            n.aggregation = *g;
        }
        assert_eq!(printed(&g), through_serde(&g));
    }
}
