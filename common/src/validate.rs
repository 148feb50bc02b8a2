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

    /// `path` is only formatted for a value refused: a valid genome formats no path.
    fn finite_in(&mut self, path: impl FnOnce() -> String, v: f64, bounds: Option<(f64, f64)>) {
        if !v.is_finite() {
            self.push(path(), format!("must be a finite number, got {v}"));
        } else if let Some((lo, hi)) = bounds
            && !(lo..=hi).contains(&v)
        {
            self.push(path(), format!("must lie in [{lo}, {hi}], got {v}"));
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
                    || format!("controller.clones[{i}]"),
                    net,
                    &NeatConfig::THREE_TO_ONE,
                    &mut e,
                );
            }
        }
        (ControllerKind::Centralized, None, Some(net)) => {
            network(
                || "controller.network".to_string(),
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
            sine(|| at("sine"), s, e);
        }
        if let Some(net) = &m.network {
            network(|| at("network"), net, &NeatConfig::THREE_TO_ONE, e);
        }
        if let Some(c) = m.clone
            && c > 1
        {
            e.push(at("clone"), format!("must be 0 or 1, got {c}"));
        }
    }
}

/// `path` names the module's `sine`, and is only called for a value refused.
fn sine(path: impl Fn() -> String, s: &SineParams, e: &mut Errors) {
    e.finite_in(
        || format!("{}.amplitude", path()),
        s.amplitude,
        Some(AMPLITUDE_BOUNDS),
    );
    e.finite_in(|| format!("{}.phase", path()), s.phase, None);
    e.finite_in(
        || format!("{}.offset", path()),
        s.offset,
        Some(OFFSET_BOUNDS),
    );
}

/// A network must have the shape its config defines: output keys `0..m` present, hidden keys
/// `≥ m`, unique keys, sources among the input pins and nodes, targets among the nodes, no
/// duplicate pair, and every value finite and within its attribute's bounds.
///
/// A valid network (nearly every one: every genome a worker receives) is accepted by
/// [`network_is_valid`] without building a path or a message; only an invalid one is walked
/// again to report each problem. A centralized genome's 2,700 connections took about 0.5 ms to
/// check with a path formatted per value.
fn network(path: impl FnOnce() -> String, net: &Network, config: &NeatConfig, e: &mut Errors) {
    if !network_is_valid(net, config) {
        network_errors(&path(), net, config, e);
    }
}

/// Exactly the checks of [`network_errors`], as a yes or no: true when it would report nothing.
/// It runs for every genome a worker receives, so it avoids work a valid network does not need:
/// node keys usually come in order and are only sorted if not, and duplicate connections are
/// found with one bit per possible (source, target) pair, indexed by the pins and the nodes'
/// ranks, instead of sorting the pairs (a centralized network has some 700).
fn network_is_valid(net: &Network, config: &NeatConfig) -> bool {
    /// The most bits the pair grid may take (128 KB); larger networks sort their pairs.
    const MAX_GRID_BITS: usize = 1 << 20;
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
    if !keys.is_sorted() {
        keys.sort_unstable();
    }
    if keys.windows(2).any(|w| w[0] == w[1]) {
        return false;
    }
    // The keys are unique and >= 0, so output keys 0..m, once present, are ranks 0..m: a key
    // is first tried as its own rank (`keys[r] == key` means rank `r`), and only hidden keys,
    // numbered from a counter the run shares, are searched. The search for every connection's
    // two ends was most of this check's cost for a centralized network.
    let rank = |key: i64| match keys.get(key as usize) {
        Some(&at) if at == key => Some(key as usize),
        _ => keys.binary_search(&key).ok(),
    };
    if !(0..m).all(|o| rank(o).is_some()) {
        return false;
    }
    // Pin -(i+1) is source i; node of rank r is source k + r.
    let (sources, targets) = (k as usize + keys.len(), keys.len());
    let mut grid = (sources.saturating_mul(targets) <= MAX_GRID_BITS)
        .then(|| vec![0u64; (sources * targets).div_ceil(64)]);
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    for c in &net.connections {
        let source = if c.source < 0 {
            (c.source >= -k).then(|| (-c.source - 1) as usize)
        } else {
            rank(c.source).map(|r| k as usize + r)
        };
        let target = if c.target < 0 { None } else { rank(c.target) };
        let (Some(source), Some(target)) = (source, target) else {
            return false;
        };
        if !within(c.weight, &config.weight) {
            return false;
        }
        match &mut grid {
            Some(grid) => {
                let bit = source * targets + target;
                let (word, mask) = (bit / 64, 1u64 << (bit % 64));
                if grid[word] & mask != 0 {
                    return false;
                }
                grid[word] |= mask;
            }
            None => pairs.push((source, target)),
        }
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
            || format!("{at}.bias"),
            n.bias,
            Some((config.bias.min, config.bias.max)),
        );
        e.finite_in(
            || format!("{at}.response"),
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
            || format!("{at}.weight"),
            c.weight,
            Some((config.weight.min, config.weight.max)),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::neat_genome::NodeGene;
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
            // Valid, but nodes out of key order: the fast check sorts them.
            14 => net.nodes.reverse(),
            // So many nodes that the pair grid would be too large: the fast check sorts pairs
            // (invalid whenever the case also duplicates a connection, as every fourth does).
            15 => {
                let hidden = net.nodes[node].clone();
                let top = net.nodes.iter().map(|n| n.key).max().unwrap_or(0);
                net.nodes.extend((1..=1_100).map(|i| NodeGene {
                    key: top + 2 * i,
                    ..hidden.clone()
                }));
                if has_conn && rng.below(2) == 0 {
                    let c = net.connections[conn].clone();
                    net.connections.insert(0, c);
                }
            }
            _ => {}
        }
    }

    /// The fast check accepts exactly the networks the detailed walk finds nothing wrong with,
    /// over random networks of both shapes, half of them changed in one of 15 ways (13 spoil
    /// them; two keep them valid but take the fast check's other paths).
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
                    1 + (i as usize / 2) % 15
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
            valid >= 420 && invalid >= 320,
            "{valid} valid, {invalid} invalid"
        );
    }
}
