//! Validation of decoded genomes: everything the JSON types cannot express.
//!
//! A bad genome is a value, never a panic: each problem becomes a [`ValidationError`] with the
//! path of the offending field (`body.modules[7].children[1]`, `controller.clones[0].connections[3].target`).

use crate::body::{MAX_MODULES, SLOTS};
use crate::controller::neat_genome::{FloatAttribute, NeatConfig, Network};
use crate::controller::sine::{AMPLITUDE_BOUNDS, OFFSET_BOUNDS, SineParams};
use crate::format::{FORMAT_VERSION, GenomeJson, ModuleJson};
use crate::presets::ControllerKind;
use std::collections::HashSet;

/// The largest node key accepted. neat numbers nodes from a counter shared by all genomes of a
/// run, so keys grow into the thousands; this bound only keeps arithmetic on keys safe.
pub const MAX_NODE_KEY: i64 = 1 << 40;

/// One problem with a genome, at a path.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{reason}", if path.is_empty() { String::new() } else { format!("{path}: ") })]
pub struct ValidationError {
    /// Dotted path of the field (empty for the document as a whole).
    pub path: String,
    /// What is wrong with it.
    pub reason: String,
}

impl ValidationError {
    /// A problem at `path`.
    pub fn new(path: impl Into<String>, reason: impl Into<String>) -> Self {
        ValidationError {
            path: path.into(),
            reason: reason.into(),
        }
    }
}

struct Errors(Vec<ValidationError>);

impl Errors {
    fn push(&mut self, path: impl Into<String>, reason: impl Into<String>) {
        self.0.push(ValidationError::new(path, reason));
    }

    fn finite_in(&mut self, path: String, v: f64, bounds: Option<(f64, f64)>) {
        if !v.is_finite() {
            self.push(path, format!("must be a finite number, got {v}"));
        } else if let Some((lo, hi)) = bounds
            && !(lo..=hi).contains(&v)
        {
            self.push(path, format!("must lie in [{lo}, {hi}], got {v}"));
        }
    }
}

/// Validates a decoded document; an empty list means it converts to a [`crate::Genome`].
pub(crate) fn genome_json(g: &GenomeJson) -> Vec<ValidationError> {
    let mut e = Errors(Vec::new());
    if g.format_version != FORMAT_VERSION {
        e.push(
            "format_version",
            format!(
                "unsupported format version {} (this build reads {FORMAT_VERSION})",
                g.format_version
            ),
        );
        return e.0;
    }
    let modules = &g.body.modules;
    body_shape(modules, &mut e);
    let kind = g.controller.kind;
    payloads(kind, modules, &mut e);
    let c = &g.controller;
    match (kind, &c.clones, &c.network) {
        (ControllerKind::Copy, Some(clones), None) => {
            if clones.len() != 2 {
                e.push(
                    "controller.clones",
                    format!("copy needs exactly 2 networks, got {}", clones.len()),
                );
            }
            for (i, net) in clones.iter().enumerate() {
                network(
                    &format!("controller.clones[{i}]"),
                    net,
                    &NeatConfig::THREE_TO_ONE,
                    &mut e,
                );
            }
        }
        (ControllerKind::Centralized, None, Some(net)) => {
            network(
                "controller.network",
                net,
                &NeatConfig::FORTY_FIVE_TO_FIFTEEN,
                &mut e,
            );
        }
        (ControllerKind::Sine | ControllerKind::Decentralized, None, None) => {}
        (kind, _, _) => {
            let want = match kind {
                ControllerKind::Copy => "controller.clones (and no controller.network)",
                ControllerKind::Centralized => "controller.network (and no controller.clones)",
                _ => "neither controller.clones nor controller.network",
            };
            e.push("controller", format!("a {kind} genome has {want}"));
        }
    }
    e.0
}

/// The module list must be one tree in depth-first pre-order with at most 50 modules.
fn body_shape(modules: &[ModuleJson], e: &mut Errors) {
    if modules.is_empty() {
        e.push("body.modules", "a body needs at least its root module");
        return;
    }
    if modules.len() > MAX_MODULES {
        e.push(
            "body.modules",
            format!("{} modules exceed the cap of {MAX_MODULES}", modules.len()),
        );
    }
    let mut shape_ok = true;
    for (i, m) in modules.iter().enumerate() {
        if m.children.len() != SLOTS {
            e.push(
                format!("body.modules[{i}].children"),
                format!(
                    "must list exactly {SLOTS} slots (top, +x, -x), got {}",
                    m.children.len()
                ),
            );
            shape_ok = false;
        }
        for (s, c) in m.children.iter().enumerate() {
            if let Some(c) = *c
                && c >= modules.len()
            {
                e.push(
                    format!("body.modules[{i}].children[{s}]"),
                    format!("module {c} does not exist (the body has {})", modules.len()),
                );
                shape_ok = false;
            }
        }
    }
    if !shape_ok || modules.len() > MAX_MODULES {
        return;
    }
    // Walk the tree from the root in DFS pre-order: the k-th module reached must be index k.
    // Requiring each child to be exactly the next index also rules out sharing and cycles.
    fn walk(i: usize, modules: &[ModuleJson], next: &mut usize, e: &mut Errors) -> bool {
        for (s, c) in modules[i].children.iter().enumerate() {
            let Some(c) = *c else { continue };
            if c != *next {
                e.push(
                    format!("body.modules[{i}].children[{s}]"),
                    format!(
                        "expected module {next} here (modules are listed in depth-first \
                         pre-order and form one tree), got {c}"
                    ),
                );
                return false;
            }
            *next += 1;
            if !walk(c, modules, next, e) {
                return false;
            }
        }
        true
    }
    let mut next = 1;
    if walk(0, modules, &mut next, e) && next != modules.len() {
        e.push(
            format!("body.modules[{next}]"),
            "is not reachable from the root (module 0)",
        );
    }
}

/// Each module carries exactly the payload its controller type needs.
fn payloads(kind: ControllerKind, modules: &[ModuleJson], e: &mut Errors) {
    for (i, m) in modules.iter().enumerate() {
        let at = |f: &str| format!("body.modules[{i}].{f}");
        let present = [
            ("sine", m.sine.is_some(), kind == ControllerKind::Sine),
            (
                "network",
                m.network.is_some(),
                kind == ControllerKind::Decentralized,
            ),
            ("clone", m.clone.is_some(), kind == ControllerKind::Copy),
        ];
        for (field, has, wanted) in present {
            if has && !wanted {
                e.push(at(field), format!("a {kind} module has no {field}"));
            }
            if wanted && !has {
                e.push(at(field), format!("missing: every {kind} module needs one"));
            }
        }
        if let Some(s) = &m.sine {
            sine(&at("sine"), s, e);
        }
        if let Some(net) = &m.network {
            network(&at("network"), net, &NeatConfig::THREE_TO_ONE, e);
        }
        if let Some(c) = m.clone
            && c > 1
        {
            e.push(at("clone"), format!("must be 0 or 1, got {c}"));
        }
    }
}

fn sine(path: &str, s: &SineParams, e: &mut Errors) {
    e.finite_in(
        format!("{path}.amplitude"),
        s.amplitude,
        Some(AMPLITUDE_BOUNDS),
    );
    e.finite_in(format!("{path}.phase"), s.phase, None);
    e.finite_in(format!("{path}.offset"), s.offset, Some(OFFSET_BOUNDS));
}

/// A network must have the shape its config defines: output keys `0..m` present, hidden keys
/// `≥ m`, unique keys, sources among the input pins and nodes, targets among the nodes, no
/// duplicate pair, and every value finite and within its attribute's bounds.
///
/// A valid network (nearly every one: every genome a worker receives) is accepted by
/// [`network_is_valid`] without building a path or a message; only an invalid one is walked
/// again to report each problem. A centralized genome's 2,700 connections took about 0.5 ms to
/// check with a path formatted per value.
fn network(path: &str, net: &Network, config: &NeatConfig, e: &mut Errors) {
    if !network_is_valid(net, config) {
        network_errors(path, net, config, e);
    }
}

/// Exactly the checks of [`network_errors`], as a yes or no: true when it would report nothing.
fn network_is_valid(net: &Network, config: &NeatConfig) -> bool {
    let m = config.outputs as i64;
    let k = config.inputs as i64;
    let within = |v: f64, a: &FloatAttribute| v.is_finite() && (a.min..=a.max).contains(&v);
    let mut keys: Vec<i64> = Vec::with_capacity(net.nodes.len());
    for n in &net.nodes {
        if n.key < 0 || !within(n.bias, &config.bias) || !within(n.response, &config.response) {
            return false;
        }
        keys.push(n.key);
    }
    keys.sort_unstable();
    if keys.windows(2).any(|w| w[0] == w[1]) {
        return false;
    }
    let has = |key: i64| keys.binary_search(&key).is_ok();
    if !(0..m).all(has) {
        return false;
    }
    let mut pairs: Vec<(i64, i64)> = Vec::with_capacity(net.connections.len());
    for c in &net.connections {
        let source = if c.source < 0 {
            c.source >= -k
        } else {
            has(c.source)
        };
        if !source || c.target < 0 || !has(c.target) || !within(c.weight, &config.weight) {
            return false;
        }
        pairs.push((c.source, c.target));
    }
    pairs.sort_unstable();
    !pairs.windows(2).any(|w| w[0] == w[1])
}

/// Every problem of a network, each with its path.
fn network_errors(path: &str, net: &Network, config: &NeatConfig, e: &mut Errors) {
    let m = config.outputs as i64;
    let k = config.inputs as i64;
    let mut keys = HashSet::new();
    for (i, n) in net.nodes.iter().enumerate() {
        let at = format!("{path}.nodes[{i}]");
        if n.key < 0 {
            e.push(
                format!("{at}.key"),
                format!(
                    "node keys are >= 0 (input pins are not nodes), got {}",
                    n.key
                ),
            );
        }
        if !keys.insert(n.key) {
            e.push(format!("{at}.key"), format!("duplicate node key {}", n.key));
        }
        e.finite_in(
            format!("{at}.bias"),
            n.bias,
            Some((config.bias.min, config.bias.max)),
        );
        e.finite_in(
            format!("{at}.response"),
            n.response,
            Some((config.response.min, config.response.max)),
        );
    }
    for o in 0..m {
        if !keys.contains(&o) {
            e.push(
                format!("{path}.nodes"),
                format!(
                    "output node {o} is missing (this network has {m} outputs, keys 0..{})",
                    m - 1
                ),
            );
        }
    }
    let mut pairs = HashSet::new();
    for (i, c) in net.connections.iter().enumerate() {
        let at = format!("{path}.connections[{i}]");
        if c.source < 0 {
            if c.source < -k {
                e.push(
                    format!("{at}.source"),
                    format!(
                        "input pin {} does not exist (this network has {k} inputs, pins -1..-{k})",
                        c.source
                    ),
                );
            }
        } else if !keys.contains(&c.source) {
            e.push(
                format!("{at}.source"),
                format!("node {} does not exist", c.source),
            );
        }
        if c.target < 0 {
            e.push(
                format!("{at}.target"),
                format!("an input pin ({}) cannot be a target", c.target),
            );
        } else if !keys.contains(&c.target) {
            e.push(
                format!("{at}.target"),
                format!("node {} does not exist", c.target),
            );
        }
        if !pairs.insert((c.source, c.target)) {
            e.push(
                at.clone(),
                format!("duplicate connection {} -> {}", c.source, c.target),
            );
        }
        e.finite_in(
            format!("{at}.weight"),
            c.weight,
            Some((config.weight.min, config.weight.max)),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Rng, Stream};

    /// Breaks one thing in a network, or nothing (`what` 0), so both outcomes are covered.
    fn spoil(net: &mut Network, what: usize, rng: &mut Rng) {
        let node = rng.below(net.nodes.len());
        let conn = rng.below(net.connections.len().max(1));
        let has_conn = !net.connections.is_empty();
        match what {
            1 => net.nodes[node].key = -1,
            2 => net.nodes[node].key = net.nodes[(node + 1) % net.nodes.len()].key,
            3 => {
                net.nodes.remove(0);
            }
            4 => net.nodes[node].bias = f64::NAN,
            5 => net.nodes[node].response = 1e9,
            6 if has_conn => net.connections[conn].source = -1_000,
            7 if has_conn => net.connections[conn].source = 9_999,
            8 if has_conn => net.connections[conn].target = -1,
            9 if has_conn => net.connections[conn].target = 9_999,
            10 if has_conn => {
                let c = net.connections[conn].clone();
                net.connections.push(c);
            }
            11 if has_conn => net.connections[conn].weight = f64::INFINITY,
            12 if has_conn => net.connections[conn].weight = -1e9,
            13 => net.nodes[node].key += 1_000,
            _ => {}
        }
    }

    /// The fast check accepts exactly the networks the detailed walk finds nothing wrong with,
    /// over random networks of both shapes, half of them spoiled in one of 13 ways.
    #[test]
    fn the_fast_network_check_agrees_with_the_detailed_one() {
        let (mut valid, mut invalid) = (0, 0);
        for (c, config) in [NeatConfig::THREE_TO_ONE, NeatConfig::FORTY_FIVE_TO_FIFTEEN]
            .iter()
            .enumerate()
        {
            for i in 0..400u64 {
                let mut rng = Rng::new(c as u64, Stream::Initial { individual: i });
                let mut net = config.random_network(&mut rng);
                let what = if i % 2 == 0 {
                    0
                } else {
                    1 + (i as usize / 2) % 13
                };
                spoil(&mut net, what, &mut rng);
                let mut e = Errors(Vec::new());
                network_errors("n", &net, config, &mut e);
                assert_eq!(
                    network_is_valid(&net, config),
                    e.0.is_empty(),
                    "config {c}, case {i}: {:?}",
                    e.0
                );
                if e.0.is_empty() {
                    valid += 1;
                } else {
                    invalid += 1;
                }
            }
        }
        assert!(
            valid >= 400 && invalid >= 350,
            "{valid} valid, {invalid} invalid"
        );
    }
}
