//! Variation: control mutation, then body mutation (`docs/reference.md` §3–§5). There is no crossover.
//!
//! All draws of one offspring come from one [`Rng`] (its `Mutation` stream), in this fixed
//! order: the control mutation (modules in DFS order; for copy: the switches, then clone 0, then
//! clone 1), then the body mutation (breadth-first). New modules inherit their parent's
//! controller payload when they are created, which is what the original's
//! `_check_lack_of_control` pass after the mutation amounts to: the parent's control mutation of
//! this generation is already applied, and body mutation never changes a payload.

use crate::body::{Angle, Body, MAX_MODULES, Module, SLOTS, TreeNode};
use crate::controller::neat_genome::{NeatConfig, NeatMutations, NeatRates};
use crate::controller::sine::SineMutations;
use crate::genome::Genome;
use crate::presets::MutationRates;
use crate::rng::Rng;
use std::collections::VecDeque;

/// Operator weights of body mutation; a node's trial for operator `op` succeeds with
/// probability `body_rate / n × weight(op)`.
pub const BODY_WEIGHTS: BodyWeights = BodyWeights {
    angle: 0.20,
    remove: 0.25,
    add: 0.30,
    copy: 0.25,
};

/// Per-operator weights of body mutation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyWeights {
    /// Angle change.
    pub angle: f64,
    /// Subtree removal.
    pub remove: f64,
    /// New leaf.
    pub add: f64,
    /// Copy of a child subtree into a free slot of the same node.
    pub copy: f64,
}

/// Trials of one body operator: how often the trial fired, and how often it changed the genome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct OperatorCount {
    /// Trials whose uniform draw fell under the rate.
    pub fired: u32,
    /// Of those, the ones whose precondition and the module cap allowed them to act.
    pub applied: u32,
}

/// What the body mutation did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BodyMutations {
    /// Nodes visited by the pass (the initial n plus nodes added on the way, less removed ones).
    pub visited: u32,
    /// Angle changes (a root angle change is applied but has no physical effect).
    pub angle: OperatorCount,
    /// Subtree removals.
    pub remove: OperatorCount,
    /// New leaves.
    pub add: OperatorCount,
    /// Branch copies.
    pub copy: OperatorCount,
    /// Adds and copies refused by the module cap.
    pub capped: u32,
}

/// Everything one offspring's variation did, for the store and for rate tests.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct MutationLog {
    /// Body operators.
    pub body: BodyMutations,
    /// Sine parameter perturbations (sine genomes).
    pub sine: SineMutations,
    /// Network mutations, summed over every network mutated.
    pub neat: NeatMutations,
    /// Networks that were mutated (decentralized: non-root modules; copy: used clones).
    pub networks_mutated: u32,
    /// Copy clone switches.
    pub clone_switches: u32,
}

/// Mutates `genome` in place: control mutation, then body mutation.
pub fn mutate(genome: &mut Genome, rates: &MutationRates, rng: &mut Rng) -> MutationLog {
    let mut log = MutationLog::default();
    mutate_control(genome, rates, rng, &mut log);
    log.body = match genome {
        Genome::Sine { body } => mutate_body(body, rates.body, rng),
        Genome::Decentralized { body } => mutate_body(body, rates.body, rng),
        Genome::Copy { body, .. } => mutate_body(body, rates.body, rng),
        Genome::Centralized { body, .. } => mutate_body(body, rates.body, rng),
    };
    log
}

/// The control mutation of `docs/reference.md` §4 and the rate rules of its §5.
pub fn mutate_control(
    genome: &mut Genome,
    rates: &MutationRates,
    rng: &mut Rng,
    log: &mut MutationLog,
) {
    let n = genome.module_count() as f64;
    let sigma = rates.sigma;
    // Sine and decentralized divide the control rate by n; centralized and copy do not.
    let rate = if genome.kind().divides_control_by_n() {
        rates.control / n
    } else {
        rates.control
    };
    match genome {
        Genome::Sine { body } => {
            // Every parameter of every non-root module, p = control / n.
            for local in body.locals_mut().skip(1) {
                let m = local.mutate(rate, sigma, rng);
                log.sine.amplitude += m.amplitude;
                log.sine.phase += m.phase;
                log.sine.offset += m.offset;
            }
        }
        Genome::Decentralized { body } => {
            // Every non-root network with r = control / n.
            let neat = NeatRates::scaled(rate, sigma);
            for net in body.locals_mut().skip(1) {
                log.neat
                    .add(&net.mutate(&NeatConfig::THREE_TO_ONE, &neat, rng));
                log.networks_mutated += 1;
            }
        }
        Genome::Copy { body, clones } => {
            // Every module, root included, switches clone with p = control (undivided) ...
            for clone in body.locals_mut() {
                if rng.chance(rate) {
                    *clone ^= 1;
                    log.clone_switches += 1;
                }
            }
            // ... then every clone still in use is mutated with r = control (undivided).
            let neat = NeatRates::scaled(rate, sigma);
            for (index, net) in clones.iter_mut().enumerate() {
                if body.modules().iter().any(|m| usize::from(m.local) == index) {
                    log.neat
                        .add(&net.mutate(&NeatConfig::THREE_TO_ONE, &neat, rng));
                    log.networks_mutated += 1;
                }
            }
        }
        Genome::Centralized { network, .. } => {
            let neat = NeatRates::scaled(rate, sigma);
            log.neat
                .add(&network.mutate(&NeatConfig::FORTY_FIVE_TO_FIFTEEN, &neat, rng));
            log.networks_mutated += 1;
        }
    }
}

/// Body mutation (`docs/reference.md` §3): a breadth-first pass over the tree with per-node probability
/// `rate / n × weight` for each operator, tried independently in the order angle, remove, add,
/// copy. n is counted once, before the pass. Nodes added in the pass are visited later in the
/// same pass; removed subtrees are not visited. The root is never removed, and an add or copy
/// that would take the body past [`MAX_MODULES`] is not applied.
///
/// Draw order within a node: the operator's trial; then, if it fired and its precondition
/// holds, its choices (angle: the new value; remove: the slot; add: the cap check, the slot,
/// the new leaf's angle; copy: the source slot, the destination slot, then the cap check).
pub fn mutate_body<L: Clone>(body: &mut Body<L>, rate: f64, rng: &mut Rng) -> BodyMutations {
    let mut log = BodyMutations::default();
    let w = BODY_WEIGHTS;
    let p = rate / body.len() as f64;
    // A working arena: the body's modules keep their indices, new ones are appended.
    let mut arena: Vec<Module<L>> = body.modules().to_vec();
    let mut live = arena.len();
    let mut queue = VecDeque::from([0usize]);
    while let Some(v) = queue.pop_front() {
        log.visited += 1;
        if rng.chance(p * w.angle) {
            log.angle.fired += 1;
            arena[v].angle = arena[v].angle.random_other(rng);
            log.angle.applied += 1;
        }
        if rng.chance(p * w.remove) {
            log.remove.fired += 1;
            let occupied = slots(&arena[v], true);
            if !occupied.is_empty() {
                let slot = *rng.pick(&occupied);
                let child = arena[v].children[slot].take().expect("occupied slot");
                live -= subtree_size(&arena, child);
                log.remove.applied += 1;
            }
        }
        if rng.chance(p * w.add) {
            log.add.fired += 1;
            let free = slots(&arena[v], false);
            if !free.is_empty() {
                if live < MAX_MODULES {
                    let slot = *rng.pick(&free);
                    let leaf = Module {
                        angle: Angle::random(rng),
                        children: [None; SLOTS],
                        local: arena[v].local.clone(),
                    };
                    arena.push(leaf);
                    arena[v].children[slot] = Some(arena.len() - 1);
                    live += 1;
                    log.add.applied += 1;
                } else {
                    log.capped += 1;
                }
            }
        }
        if rng.chance(p * w.copy) {
            log.copy.fired += 1;
            let occupied = slots(&arena[v], true);
            let free = slots(&arena[v], false);
            if !occupied.is_empty() && !free.is_empty() {
                let source = arena[v].children[*rng.pick(&occupied)].expect("occupied slot");
                let slot = *rng.pick(&free);
                let size = subtree_size(&arena, source);
                if live + size <= MAX_MODULES {
                    let copy = deep_copy(&mut arena, source);
                    arena[v].children[slot] = Some(copy);
                    live += size;
                    log.copy.applied += 1;
                } else {
                    log.capped += 1;
                }
            }
        }
        queue.extend(arena[v].children.iter().flatten());
    }
    *body = Body::from_tree(to_tree(&arena, 0));
    debug_assert_eq!(body.len(), live);
    log
}

/// The occupied (or free) slots of a module, in slot order.
fn slots<L>(m: &Module<L>, occupied: bool) -> Vec<usize> {
    (0..SLOTS)
        .filter(|&s| m.children[s].is_some() == occupied)
        .collect()
}

fn subtree_size<L>(arena: &[Module<L>], i: usize) -> usize {
    1 + arena[i]
        .children
        .iter()
        .flatten()
        .map(|&c| subtree_size(arena, c))
        .sum::<usize>()
}

/// Appends a copy of the subtree at `i` (angles and payloads included) and returns its root.
fn deep_copy<L: Clone>(arena: &mut Vec<Module<L>>, i: usize) -> usize {
    let original = arena[i].clone();
    let index = arena.len();
    arena.push(Module {
        children: [None; SLOTS],
        ..original.clone()
    });
    for (slot, child) in original.children.iter().enumerate() {
        if let Some(c) = child {
            let copied = deep_copy(arena, *c);
            arena[index].children[slot] = Some(copied);
        }
    }
    index
}

fn to_tree<L: Clone>(arena: &[Module<L>], i: usize) -> TreeNode<L> {
    let m = &arena[i];
    TreeNode {
        angle: m.angle,
        children: m.children.map(|c| c.map(|c| Box::new(to_tree(arena, c)))),
        local: m.local.clone(),
    }
}
