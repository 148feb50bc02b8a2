//! CTRNN genomes with neat-python 0.92's semantics (`docs/reference.md` §4.2): genes, initial connectivity and
//! `DefaultGenome.mutate`.
//!
//! The data layout mirrors neat-python's so networks can be carried between the two: a
//! [`Network`] holds node genes in neat's dict order (outputs `0..m`, then hidden nodes in
//! creation order) and connection genes in neat's dict order (creation order; a re-enabled pair
//! keeps its place). Connection order is the order of summation, so it is preserved exactly.
//! Input pins are not genes: pin `-(i+1)` carries sensor `i`.
//!
//! Random draws follow neat's sequence of operations, not its random numbers (Python's Mersenne
//! Twister is not reproduced): every decision neat makes with `random()`, `gauss()` or
//! `choice()` is made here at the same point with the same probability.

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Node activation functions (neat's gain first, then a clamp to ±60).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// sin(clamp(5z))
    Sin,
    /// tanh(clamp(2.5z)), the default.
    Tanh,
    /// 1 / (1 + exp(−clamp(5z)))
    Sigmoid,
}

impl Activation {
    /// neat's option list `sin tanh sigmoid`.
    pub const ALL: [Activation; 3] = [Activation::Sin, Activation::Tanh, Activation::Sigmoid];

    /// Evaluates the activation exactly as neat-python 0.92, with `libm` for bit reproducibility.
    pub fn apply(self, z: f64) -> f64 {
        match self {
            Activation::Sin => libm::sin(clamp60(5.0 * z)),
            Activation::Tanh => libm::tanh(clamp60(2.5 * z)),
            Activation::Sigmoid => 1.0 / (1.0 + libm::exp(-clamp60(5.0 * z))),
        }
    }
}

#[cfg(feature = "reference-math")]
impl Activation {
    /// The same functions with the platform's C math library (`f64::sin` etc.) instead of
    /// `libm`. Only for checking the algorithm bit for bit against neat-python, which calls the
    /// platform's library: results may differ between machines, so evaluations never use it
    /// (feature `reference-math`, enabled only for this crate's tests).
    pub fn apply_platform_math(self, z: f64) -> f64 {
        match self {
            Activation::Sin => clamp60(5.0 * z).sin(),
            Activation::Tanh => clamp60(2.5 * z).tanh(),
            Activation::Sigmoid => 1.0 / (1.0 + (-clamp60(5.0 * z)).exp()),
        }
    }
}

/// `max(-60, min(60, z))` as neat writes it. (Only finite values reach it in a healthy episode;
/// for NaN, Rust's `min`/`max` return the other operand, where Python's would keep the NaN.)
#[allow(clippy::manual_clamp)]
fn clamp60(z: f64) -> f64 {
    f64::max(-60.0, f64::min(60.0, z))
}

/// Node aggregation functions over the weighted inputs, in connection order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Aggregation {
    /// Left-to-right sum (Python 3.11 `sum`, uncompensated).
    Sum,
    /// Left-to-right product starting at 1.0.
    Product,
    /// Smallest input.
    Min,
    /// Largest input.
    Max,
    /// Sum / count.
    Mean,
    /// neat's `median2`: the mean for ≤ 2 inputs, else the middle value (or the mean of the two
    /// middle values).
    Median,
    /// The input of largest magnitude, the first on a tie.
    Maxabs,
}

impl Aggregation {
    /// neat's option list `sum min max mean median product maxabs`.
    pub const ALL: [Aggregation; 7] = [
        Aggregation::Sum,
        Aggregation::Min,
        Aggregation::Max,
        Aggregation::Mean,
        Aggregation::Median,
        Aggregation::Product,
        Aggregation::Maxabs,
    ];

    /// Aggregates `values` (never empty: only nodes with an enabled input are evaluated).
    /// `values` may be reordered (median sorts in place).
    pub fn apply(self, values: &mut [f64]) -> f64 {
        let mean = |v: &[f64]| v.iter().fold(0.0, |a, &x| a + x) / v.len() as f64;
        match self {
            Aggregation::Sum => values.iter().fold(0.0, |a, &x| a + x),
            Aggregation::Product => values.iter().fold(1.0, |a, &x| a * x),
            // Python's max/min keep the first of equal values; for floats that only matters for
            // ±0, where "first" is what a strict comparison keeps.
            Aggregation::Min => values[1..]
                .iter()
                .fold(values[0], |a, &x| if x < a { x } else { a }),
            Aggregation::Max => values[1..]
                .iter()
                .fold(values[0], |a, &x| if x > a { x } else { a }),
            Aggregation::Mean => mean(values),
            Aggregation::Median => {
                let n = values.len();
                if n <= 2 {
                    return mean(values);
                }
                // Python's list.sort: stable, by `<` (so -0.0 and 0.0 keep their order).
                values.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
                if n % 2 == 1 {
                    values[n / 2]
                } else {
                    (values[n / 2 - 1] + values[n / 2]) / 2.0
                }
            }
            Aggregation::Maxabs => values[1..]
                .iter()
                .fold(values[0], |a, &x| if x.abs() > a.abs() { x } else { a }),
        }
    }
}

/// A node gene: an output (`key < m`) or a hidden node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeGene {
    /// Node key: outputs `0..m`, hidden nodes from `m` (gaps allowed).
    pub key: i64,
    /// Bias b.
    pub bias: f64,
    /// Response r (multiplies the aggregated input).
    pub response: f64,
    /// Activation function.
    pub activation: Activation,
    /// Aggregation function.
    pub aggregation: Aggregation,
}

/// A connection gene `source → target`. Sources may be input pins (negative keys).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConnectionGene {
    /// Source node key, or input pin `-(i+1)` for sensor `i`.
    pub source: i64,
    /// Target node key (never an input pin).
    pub target: i64,
    /// Weight.
    pub weight: f64,
    /// Disabled connections are kept in the genome but not evaluated.
    pub enabled: bool,
}

/// A CTRNN genome in neat-python's vocabulary (the JSON network object).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Network {
    /// Output and hidden node genes, in neat's dict order.
    pub nodes: Vec<NodeGene>,
    /// Connection genes, in neat's dict order (the summation order).
    pub connections: Vec<ConnectionGene>,
}

/// neat's initial connectivity options used by the original configurations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InitialConnection {
    /// Every input→hidden and hidden→output connection plus a self-loop on every node.
    FullNoDirect,
    /// The full list plus input→output pairs, shuffled, the first `round(f·len)` kept.
    PartialDirect(f64),
}

/// A float attribute's init distribution, bounds, and mutation power.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloatAttribute {
    /// Gaussian init mean.
    pub init_mean: f64,
    /// Gaussian init standard deviation.
    pub init_sd: f64,
    /// Lower clamp.
    pub min: f64,
    /// Upper clamp.
    pub max: f64,
}

impl FloatAttribute {
    /// neat's `init_value`: clamp(gauss(mean, sd)).
    pub fn init(&self, rng: &mut Rng) -> f64 {
        self.clamp(rng.normal(self.init_mean, self.init_sd))
    }

    /// neat's `clamp`: `max(min(v, max), min)`.
    #[allow(clippy::manual_clamp)]
    pub fn clamp(&self, v: f64) -> f64 {
        f64::max(f64::min(v, self.max), self.min)
    }

    /// neat's `mutate_value`: one u; u < m perturbs by N(0, σ), else u < m + q redraws.
    fn mutate(&self, v: &mut f64, m: f64, q: f64, sigma: f64, rng: &mut Rng) -> FloatMutation {
        let u = rng.uniform();
        if u < m {
            *v = self.clamp(*v + rng.normal(0.0, sigma));
            FloatMutation::Perturbed
        } else if u < q + m {
            *v = self.init(rng);
            FloatMutation::Replaced
        } else {
            FloatMutation::Kept
        }
    }
}

/// What a float attribute mutation did (for the log).
enum FloatMutation {
    Kept,
    Perturbed,
    Replaced,
}

/// The network-shape part of a neat config (`config-ctrnn-3to1`, `config-ctrnn-45to15`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeatConfig {
    /// Input pins.
    pub inputs: usize,
    /// Output nodes.
    pub outputs: usize,
    /// Initial hidden nodes.
    pub hidden: usize,
    /// Initial connectivity.
    pub initial: InitialConnection,
    /// Bias: N(0, 0.3) in [−1, 1].
    pub bias: FloatAttribute,
    /// Response: N(0, 0.3) in [−1.5, 1.5] (centred on 0, not neat's usual 1).
    pub response: FloatAttribute,
    /// Weight: N(0, 0.3) in [−1, 1].
    pub weight: FloatAttribute,
}

const BIAS: FloatAttribute = FloatAttribute {
    init_mean: 0.0,
    init_sd: 0.3,
    min: -1.0,
    max: 1.0,
};
const RESPONSE: FloatAttribute = FloatAttribute {
    init_mean: 0.0,
    init_sd: 0.3,
    min: -1.5,
    max: 1.5,
};
const WEIGHT: FloatAttribute = BIAS;

impl NeatConfig {
    /// `config-ctrnn-3to1`: one network per module (decentralized and copy).
    pub const THREE_TO_ONE: NeatConfig = NeatConfig {
        inputs: 3,
        outputs: 1,
        hidden: 3,
        initial: InitialConnection::FullNoDirect,
        bias: BIAS,
        response: RESPONSE,
        weight: WEIGHT,
    };

    /// `config-ctrnn-45to15`: the centralized network over DFS indices 0–14.
    pub const FORTY_FIVE_TO_FIFTEEN: NeatConfig = NeatConfig {
        inputs: 45,
        outputs: 15,
        hidden: 45,
        initial: InitialConnection::PartialDirect(0.2),
        bias: BIAS,
        response: RESPONSE,
        weight: WEIGHT,
    };

    fn new_node(&self, key: i64, rng: &mut Rng) -> NodeGene {
        // Attribute order as neat's DefaultNodeGene: bias, response, activation, aggregation.
        // The string attributes take their defaults (tanh, sum) without a draw.
        NodeGene {
            key,
            bias: self.bias.init(rng),
            response: self.response.init(rng),
            activation: Activation::Tanh,
            aggregation: Aggregation::Sum,
        }
    }

    fn new_connection(&self, source: i64, target: i64, rng: &mut Rng) -> ConnectionGene {
        ConnectionGene {
            source,
            target,
            weight: self.weight.init(rng),
            enabled: true,
        }
    }

    /// The input pin keys `-1, -2, …, -k`.
    pub fn input_keys(&self) -> impl Iterator<Item = i64> + use<> {
        (1..=self.inputs as i64).map(|i| -i)
    }

    /// neat's `configure_new`: output nodes, hidden nodes, then the initial connections.
    pub fn random_network(&self, rng: &mut Rng) -> Network {
        let mut nodes: Vec<NodeGene> = (0..self.outputs as i64)
            .map(|k| self.new_node(k, rng))
            .collect();
        let first_hidden = self.outputs as i64;
        for h in 0..self.hidden as i64 {
            nodes.push(self.new_node(first_hidden + h, rng));
        }
        let outputs: Vec<i64> = (0..self.outputs as i64).collect();
        let hidden: Vec<i64> = (first_hidden..first_hidden + self.hidden as i64).collect();
        let direct = matches!(self.initial, InitialConnection::PartialDirect(_));
        // neat's compute_full_connections, in its order.
        let mut pairs = Vec::new();
        if !hidden.is_empty() {
            for i in self.input_keys() {
                pairs.extend(hidden.iter().map(|&h| (i, h)));
            }
            for &h in &hidden {
                pairs.extend(outputs.iter().map(|&o| (h, o)));
            }
        }
        if direct || hidden.is_empty() {
            for i in self.input_keys() {
                pairs.extend(outputs.iter().map(|&o| (i, o)));
            }
        }
        pairs.extend(nodes.iter().map(|n| (n.key, n.key)));
        if let InitialConnection::PartialDirect(fraction) = self.initial {
            rng.shuffle(&mut pairs);
            // Python's round() rounds half to even.
            let keep = (pairs.len() as f64 * fraction).round_ties_even() as usize;
            pairs.truncate(keep);
        }
        let connections = pairs
            .into_iter()
            .map(|(s, t)| self.new_connection(s, t, rng))
            .collect();
        Network { nodes, connections }
    }
}

/// neat mutation probabilities in force for scale `r` (the original overwrote neat's config
/// rates before every mutation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeatRates {
    /// Node add, node delete, connection add, connection delete: 0.2r each.
    pub structural: f64,
    /// Weight perturb / replace: 0.8r / 0.1r.
    pub weight: (f64, f64),
    /// Bias perturb / replace: 0.8r / 0.1r.
    pub bias: (f64, f64),
    /// Response perturb / replace: 0.2r / 0.1r.
    pub response: (f64, f64),
    /// Activation re-pick: 0.2r.
    pub activation: f64,
    /// Aggregation re-pick: 0.1r.
    pub aggregation: f64,
    /// Enabled coin flip: 0.01r.
    pub enabled: f64,
    /// σ of every perturbation (neat's `mutate_power`): 0.2 in the paper.
    pub sigma: f64,
}

impl NeatRates {
    /// The original's rate table for scale `r` with perturbation σ `sigma`.
    pub fn scaled(r: f64, sigma: f64) -> Self {
        NeatRates {
            structural: 0.2 * r,
            weight: (0.8 * r, 0.1 * r),
            bias: (0.8 * r, 0.1 * r),
            response: (0.2 * r, 0.1 * r),
            activation: 0.2 * r,
            aggregation: 0.1 * r,
            enabled: 0.01 * r,
            sigma,
        }
    }
}

/// Counts of what one or more network mutations did (`fired` trials included when they had no
/// effect, so the counts can be compared with the rates).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct NeatMutations {
    /// Add-node trials that fired.
    pub add_node: u32,
    /// Delete-node trials that fired.
    pub delete_node: u32,
    /// Add-connection trials that fired (including the one an empty add-node turns into).
    pub add_connection: u32,
    /// Delete-connection trials that fired.
    pub delete_connection: u32,
    /// Weight perturbations.
    pub weight_perturb: u32,
    /// Weight redraws.
    pub weight_replace: u32,
    /// Bias perturbations.
    pub bias_perturb: u32,
    /// Bias redraws.
    pub bias_replace: u32,
    /// Response perturbations.
    pub response_perturb: u32,
    /// Response redraws.
    pub response_replace: u32,
    /// Activation re-picks (the same value may come up).
    pub activation: u32,
    /// Aggregation re-picks.
    pub aggregation: u32,
    /// Enabled coin flips.
    pub enabled: u32,
}

impl NeatMutations {
    /// Adds another log's counts to this one.
    pub fn add(&mut self, o: &NeatMutations) {
        self.add_node += o.add_node;
        self.delete_node += o.delete_node;
        self.add_connection += o.add_connection;
        self.delete_connection += o.delete_connection;
        self.weight_perturb += o.weight_perturb;
        self.weight_replace += o.weight_replace;
        self.bias_perturb += o.bias_perturb;
        self.bias_replace += o.bias_replace;
        self.response_perturb += o.response_perturb;
        self.response_replace += o.response_replace;
        self.activation += o.activation;
        self.aggregation += o.aggregation;
        self.enabled += o.enabled;
    }
}

fn tally(outcome: FloatMutation, perturb: &mut u32, replace: &mut u32) {
    match outcome {
        FloatMutation::Perturbed => *perturb += 1,
        FloatMutation::Replaced => *replace += 1,
        FloatMutation::Kept => {}
    }
}

impl Network {
    fn is_output(&self, key: i64, config: &NeatConfig) -> bool {
        (0..config.outputs as i64).contains(&key)
    }

    fn connection_index(&self, source: i64, target: i64) -> Option<usize> {
        self.connections
            .iter()
            .position(|c| c.source == source && c.target == target)
    }

    /// Key for a new hidden node: one past the largest key (neat numbers from a counter; keys
    /// only name nodes, so any unused key is equivalent).
    fn new_node_key(&self) -> i64 {
        self.nodes.iter().map(|n| n.key).max().map_or(0, |k| k + 1)
    }

    /// neat's `DefaultGenome.mutate` with `single_structural_mutation = False` and
    /// `structural_mutation_surer = True`: four independent structural trials, then every
    /// connection (weight, enabled) and every node (bias, response, activation, aggregation).
    pub fn mutate(
        &mut self,
        config: &NeatConfig,
        rates: &NeatRates,
        rng: &mut Rng,
    ) -> NeatMutations {
        let mut log = NeatMutations::default();
        if rng.chance(rates.structural) {
            log.add_node += 1;
            self.mutate_add_node(config, rng, &mut log);
        }
        if rng.chance(rates.structural) {
            log.delete_node += 1;
            self.mutate_delete_node(config, rng);
        }
        if rng.chance(rates.structural) {
            log.add_connection += 1;
            self.mutate_add_connection(config, rng);
        }
        if rng.chance(rates.structural) {
            log.delete_connection += 1;
            if !self.connections.is_empty() {
                let i = rng.below(self.connections.len());
                self.connections.remove(i);
            }
        }
        let sigma = rates.sigma;
        for c in &mut self.connections {
            let code =
                config
                    .weight
                    .mutate(&mut c.weight, rates.weight.0, rates.weight.1, sigma, rng);
            tally(code, &mut log.weight_perturb, &mut log.weight_replace);
            if rates.enabled > 0.0 && rng.chance(rates.enabled) {
                c.enabled = rng.chance(0.5);
                log.enabled += 1;
            }
        }
        for n in &mut self.nodes {
            let code = config
                .bias
                .mutate(&mut n.bias, rates.bias.0, rates.bias.1, sigma, rng);
            tally(code, &mut log.bias_perturb, &mut log.bias_replace);
            let code = config.response.mutate(
                &mut n.response,
                rates.response.0,
                rates.response.1,
                sigma,
                rng,
            );
            tally(code, &mut log.response_perturb, &mut log.response_replace);
            if rates.activation > 0.0 && rng.chance(rates.activation) {
                n.activation = *rng.pick(&Activation::ALL);
                log.activation += 1;
            }
            if rates.aggregation > 0.0 && rng.chance(rates.aggregation) {
                n.aggregation = *rng.pick(&Aggregation::ALL);
                log.aggregation += 1;
            }
        }
        log
    }

    /// Splits a uniformly chosen connection (enabled or not) with a new hidden node; with no
    /// connection at all, adds a connection instead (`structural_mutation_surer`).
    fn mutate_add_node(&mut self, config: &NeatConfig, rng: &mut Rng, log: &mut NeatMutations) {
        if self.connections.is_empty() {
            log.add_connection += 1;
            self.mutate_add_connection(config, rng);
            return;
        }
        let split = rng.below(self.connections.len());
        let key = self.new_node_key();
        let node = config.new_node(key, rng);
        self.nodes.push(node);
        let old = &mut self.connections[split];
        old.enabled = false;
        let (source, target, weight) = (old.source, old.target, old.weight);
        self.connections.push(ConnectionGene {
            source,
            target: key,
            weight: 1.0,
            enabled: true,
        });
        self.connections.push(ConnectionGene {
            source: key,
            target,
            weight,
            enabled: true,
        });
    }

    /// Removes a uniformly chosen hidden node with all its connections.
    fn mutate_delete_node(&mut self, config: &NeatConfig, rng: &mut Rng) {
        let hidden: Vec<i64> = self
            .nodes
            .iter()
            .map(|n| n.key)
            .filter(|&k| !self.is_output(k, config))
            .collect();
        if hidden.is_empty() {
            return;
        }
        let key = *rng.pick(&hidden);
        self.connections
            .retain(|c| c.source != key && c.target != key);
        self.nodes.retain(|n| n.key != key);
    }

    /// neat's `mutate_add_connection`: target uniform over nodes, source uniform over nodes and
    /// input pins; an existing pair is re-enabled; output→output pairs are refused.
    fn mutate_add_connection(&mut self, config: &NeatConfig, rng: &mut Rng) {
        let targets: Vec<i64> = self.nodes.iter().map(|n| n.key).collect();
        let target = *rng.pick(&targets);
        let sources: Vec<i64> = targets.iter().copied().chain(config.input_keys()).collect();
        let source = *rng.pick(&sources);
        if let Some(i) = self.connection_index(source, target) {
            self.connections[i].enabled = true;
            return;
        }
        if self.is_output(source, config) && self.is_output(target, config) {
            return;
        }
        let c = config.new_connection(source, target, rng);
        self.connections.push(c);
    }

    /// Number of real-valued parameters: a bias and a response per node, a weight per
    /// connection.
    pub fn parameter_count(&self) -> usize {
        2 * self.nodes.len() + self.connections.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn rng(i: u64) -> Rng {
        Rng::new(11, Stream::Initial { individual: i })
    }

    #[test]
    fn initial_connectivity_counts() {
        let net = NeatConfig::THREE_TO_ONE.random_network(&mut rng(0));
        assert_eq!(net.nodes.len(), 4);
        assert_eq!(net.connections.len(), 16);
        assert!(net.connections.iter().all(|c| c.enabled));
        let central = NeatConfig::FORTY_FIVE_TO_FIFTEEN.random_network(&mut rng(1));
        assert_eq!(central.nodes.len(), 60);
        assert_eq!(central.connections.len(), 687);
        // Initial draws are clamped to the bounds.
        for n in &central.nodes {
            assert!((-1.0..=1.0).contains(&n.bias) && (-1.5..=1.5).contains(&n.response));
        }
    }

    #[test]
    fn aggregations_follow_neat() {
        let agg = |a: Aggregation, v: &[f64]| a.apply(&mut v.to_vec());
        assert_eq!(agg(Aggregation::Median, &[3.0, 1.0]), 2.0);
        assert_eq!(agg(Aggregation::Median, &[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(agg(Aggregation::Median, &[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(agg(Aggregation::Maxabs, &[0.5, -0.5, 0.2]), 0.5);
        assert_eq!(agg(Aggregation::Maxabs, &[-0.5, 0.5]), -0.5);
        assert_eq!(agg(Aggregation::Product, &[2.0, -3.0]), -6.0);
        assert_eq!(agg(Aggregation::Mean, &[1.0, 2.0, 6.0]), 3.0);
        assert_eq!(agg(Aggregation::Min, &[1.0, -2.0, 6.0]), -2.0);
        assert_eq!(agg(Aggregation::Max, &[1.0, -2.0, 6.0]), 6.0);
    }

    #[test]
    fn splitting_a_self_loop_links_through_the_new_node() {
        let config = NeatConfig::THREE_TO_ONE;
        let mut net = Network {
            nodes: vec![config.new_node(0, &mut rng(2))],
            connections: vec![ConnectionGene {
                source: 0,
                target: 0,
                weight: 0.7,
                enabled: true,
            }],
        };
        let mut log = NeatMutations::default();
        net.mutate_add_node(&config, &mut rng(3), &mut log);
        assert_eq!(net.nodes.len(), 2);
        assert!(!net.connections[0].enabled);
        assert_eq!(
            (net.connections[1].source, net.connections[1].target),
            (0, 1)
        );
        assert_eq!(net.connections[1].weight, 1.0);
        assert_eq!(
            (net.connections[2].source, net.connections[2].target),
            (1, 0)
        );
        assert_eq!(net.connections[2].weight, 0.7);
    }
}
