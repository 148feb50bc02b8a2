//! The CTRNN evaluator: neat-python 0.92's `neat.ctrnn.CTRNN`, exactly, or the corrected update.
//!
//! A [`Ctrnn`] is compiled once per evaluation from a [`Network`] genome: node keys are mapped to
//! dense slots (input pins first), disabled connections dropped, and only nodes with at least one
//! enabled incoming connection evaluated (every other node reads 0 and its bias is ignored, which
//! gives the same outputs as neat's `required_for_output` pruning). Stepping does not allocate.

use super::neat_genome::{Activation, Aggregation, Network};
use serde::{Deserialize, Serialize};

/// The time constant τ of every node (neat's `time_constant` argument in the original).
pub const TIME_CONSTANT: f64 = 0.2;

/// How a CTRNN advances and what it returns: the evaluation setting `ctrnn_update`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CtrnnUpdate {
    /// neat-python 0.92 as released and as the paper ran it: two value buffers alternate, the
    /// leak term reads the state from two steps back, and `advance` returns the buffer it *read*,
    /// so the action at control step k is the output computed at step k−1 (the first call after
    /// a reset returns 0).
    #[default]
    #[serde(rename = "neat-0.92")]
    Neat092,
    /// The corrected update (neat-python's later fix of both double-buffer bugs): each step reads
    /// the previous state and returns the state it just computed.
    #[serde(rename = "corrected")]
    Corrected,
}

impl CtrnnUpdate {
    /// The setting's name as written in TOML and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            CtrnnUpdate::Neat092 => "neat-0.92",
            CtrnnUpdate::Corrected => "corrected",
        }
    }
}

impl std::str::FromStr for CtrnnUpdate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "neat-0.92" => Ok(CtrnnUpdate::Neat092),
            "corrected" => Ok(CtrnnUpdate::Corrected),
            _ => Err(format!(
                "unknown ctrnn_update {s:?}: expected \"neat-0.92\" or \"corrected\""
            )),
        }
    }
}

#[derive(Debug, Clone)]
struct NodeEval {
    slot: usize,
    bias: f64,
    response: f64,
    activation: Activation,
    aggregation: Aggregation,
    /// Range into `Ctrnn::links`.
    links: std::ops::Range<usize>,
}

/// A compiled CTRNN with its state.
#[derive(Debug, Clone)]
pub struct Ctrnn {
    inputs: usize,
    /// Slot of each output key 0..m (an output that is never evaluated keeps reading 0).
    output_slots: Vec<usize>,
    evals: Vec<NodeEval>,
    /// (source slot, weight), grouped by target in `evals` order, in connection order.
    links: Vec<(usize, f64)>,
    values: [Vec<f64>; 2],
    active: usize,
    time: f64,
    update: CtrnnUpdate,
    time_constant: f64,
    #[cfg(feature = "reference-math")]
    platform_math: bool,
    scratch: Vec<f64>,
    outputs: Vec<f64>,
}

impl Ctrnn {
    /// Compiles `network` with `inputs` input pins and `outputs` output nodes (keys `0..outputs`),
    /// all states 0 and the clock at 0, as at the start of an evaluation.
    ///
    /// The network must be valid for that shape (decoded genomes are; in-memory ones can be
    /// checked with [`crate::Genome::validate`]): a missing node is a caller bug and panics.
    pub fn new(network: &Network, inputs: usize, outputs: usize, update: CtrnnUpdate) -> Self {
        // Slots: input pins 0..k (pin -(i+1) -> slot i), then the nodes in genome order.
        let slot_of = |key: i64| -> usize {
            if key < 0 {
                (-key - 1) as usize
            } else {
                inputs
                    + network
                        .nodes
                        .iter()
                        .position(|n| n.key == key)
                        .unwrap_or_else(|| panic!("connection to unknown node {key}"))
            }
        };
        // neat gathers enabled connections per target in connection order and evaluates the
        // targets in the order their first connection appears; the order of evaluation does not
        // change any value (all nodes read the other buffer), the order within a node does.
        let mut targets: Vec<i64> = Vec::new();
        for c in network.connections.iter().filter(|c| c.enabled) {
            if !targets.contains(&c.target) {
                targets.push(c.target);
            }
        }
        let mut evals = Vec::with_capacity(targets.len());
        let mut links = Vec::new();
        for &t in &targets {
            let start = links.len();
            links.extend(
                network
                    .connections
                    .iter()
                    .filter(|c| c.enabled && c.target == t)
                    .map(|c| (slot_of(c.source), c.weight)),
            );
            let slot = slot_of(t);
            let node = &network.nodes[slot - inputs];
            evals.push(NodeEval {
                slot,
                bias: node.bias,
                response: node.response,
                activation: node.activation,
                aggregation: node.aggregation,
                links: start..links.len(),
            });
        }
        let size = inputs + network.nodes.len();
        let max_links = evals.iter().map(|e| e.links.len()).max().unwrap_or(0);
        Ctrnn {
            inputs,
            output_slots: (0..outputs as i64).map(slot_of).collect(),
            evals,
            links,
            values: [vec![0.0; size], vec![0.0; size]],
            active: 0,
            time: 0.0,
            update,
            time_constant: TIME_CONSTANT,
            #[cfg(feature = "reference-math")]
            platform_math: false,
            scratch: Vec::with_capacity(max_links),
            outputs: vec![0.0; outputs],
        }
    }

    /// Uses time constant `tau` for every node instead of [`TIME_CONSTANT`] (for experiments with
    /// leaky integration, and for neat-python's own test cases).
    pub fn with_time_constant(mut self, tau: f64) -> Self {
        self.time_constant = tau;
        self
    }

    /// Evaluates activations with the platform's math library instead of `libm`: only for the
    /// bit-for-bit comparison with neat-python (see `Activation::apply_platform_math`).
    #[cfg(feature = "reference-math")]
    pub fn with_platform_math(mut self) -> Self {
        self.platform_math = true;
        self
    }

    /// Advances by `advance_time` seconds in Euler steps of at most `time_step` with constant
    /// `inputs`, and returns the outputs (keys 0..m) the selected update rule reports.
    ///
    /// With [`CtrnnUpdate::Neat092`] this reproduces neat-python 0.92's `advance` operation for
    /// operation, its floating-point clock included.
    pub fn advance(&mut self, inputs: &[f64], advance_time: f64, time_step: f64) -> &[f64] {
        assert_eq!(inputs.len(), self.inputs, "CTRNN input count");
        let final_time = self.time + advance_time;
        while self.time < final_time {
            let dt = f64::min(time_step, final_time - self.time);
            // Both rules read the active buffer and write the other; they differ in which state
            // the leak term uses and in which buffer is reported.
            let read = self.active;
            self.active = 1 - self.active;
            let [a, b] = &mut self.values;
            let (ivalues, ovalues) = if read == 0 { (a, b) } else { (b, a) };
            ivalues[..self.inputs].copy_from_slice(inputs);
            ovalues[..self.inputs].copy_from_slice(inputs);
            let ratio = dt / self.time_constant;
            for e in &self.evals {
                self.scratch.clear();
                self.scratch.extend(
                    self.links[e.links.clone()]
                        .iter()
                        .map(|&(s, w)| ivalues[s] * w),
                );
                let s = e.aggregation.apply(&mut self.scratch);
                let x = e.bias + e.response * s;
                #[cfg(feature = "reference-math")]
                let z = if self.platform_math {
                    e.activation.apply_platform_math(x)
                } else {
                    e.activation.apply(x)
                };
                #[cfg(not(feature = "reference-math"))]
                let z = e.activation.apply(x);
                let previous = match self.update {
                    CtrnnUpdate::Neat092 => ovalues[e.slot],
                    CtrnnUpdate::Corrected => ivalues[e.slot],
                };
                ovalues[e.slot] = previous + ratio * (-previous + z);
            }
            self.time += dt;
        }
        let reported = match self.update {
            // The buffer read last: after the swap, `values[1 - active]`.
            CtrnnUpdate::Neat092 => &self.values[1 - self.active],
            // The buffer written last: the new active one.
            CtrnnUpdate::Corrected => &self.values[self.active],
        };
        for (o, &slot) in self.outputs.iter_mut().zip(&self.output_slots) {
            *o = reported[slot];
        }
        &self.outputs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::neat_genome::{ConnectionGene, NodeGene};

    /// One output with a direct input connection and bias 0, response 1: z = tanh(2.5·w·x).
    fn direct() -> Network {
        Network {
            nodes: vec![NodeGene {
                key: 0,
                bias: 0.0,
                response: 1.0,
                activation: Activation::Tanh,
                aggregation: Aggregation::Sum,
            }],
            connections: vec![ConnectionGene {
                source: -1,
                target: 0,
                weight: 0.5,
                enabled: true,
            }],
        }
    }

    #[test]
    fn neat_092_lags_one_step_and_corrected_does_not() {
        let net = direct();
        let inputs = [1.0, -1.0, 0.5];
        let z = |x: f64| libm::tanh(2.5 * 0.5 * x);
        let mut lagged = Ctrnn::new(&net, 1, 1, CtrnnUpdate::Neat092);
        let mut fixed = Ctrnn::new(&net, 1, 1, CtrnnUpdate::Corrected);
        let mut prev = 0.0;
        for &x in &inputs {
            assert_eq!(lagged.advance(&[x], 0.2, 0.2)[0], prev);
            assert_eq!(fixed.advance(&[x], 0.2, 0.2)[0], z(x));
            prev = z(x);
        }
    }

    #[test]
    fn unevaluated_outputs_read_zero() {
        let mut net = direct();
        net.connections[0].enabled = false;
        net.nodes[0].bias = 0.9;
        let mut c = Ctrnn::new(&net, 1, 1, CtrnnUpdate::Corrected);
        assert_eq!(c.advance(&[1.0], 0.2, 0.2)[0], 0.0);
    }
}
