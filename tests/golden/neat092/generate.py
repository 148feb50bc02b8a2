#!/usr/bin/env python3
"""Golden-vector generator: neat-python 0.92's CTRNN and DefaultGenome.mutate.

Run through generate.sh (it makes a throwaway venv with neat-python==0.92).
Writes, next to this file (or into --out-dir):

* ctrnn_golden.json    networks, input sequences and the outputs that
                       neat.ctrnn.CTRNN.advance returns for them;
* mutation_rates.json  per-call statistics of DefaultGenome.mutate at given
                       rate scales, measured by a before/after diff of the
                       network JSON (the diff is defined in diff_networks and
                       in README.md).

Everything is seeded, so a rerun on the same Python minor version reproduces
both files byte for byte.
"""

import sys

# Python 3.12 made the builtin sum() of floats use compensated (Neumaier)
# summation.  neat 0.92's 'sum' and 'mean' aggregations call sum(), so on
# 3.12+ the outputs would no longer be those of the Pythons neat 0.92 ran on
# (plain left-to-right double addition, which is what the Rust side does).
if sys.version_info >= (3, 12):
    sys.exit("generate.py: refusing to run on Python %d.%d: Python >= 3.12 changed float "
             "sum() to compensated summation, so neat 0.92's sum/mean aggregations would "
             "differ from plain left-to-right addition. Use Python <= 3.11 "
             "(e.g. PYTHON=python3.11 ./generate.sh)." % sys.version_info[:2])

import argparse
import json
import math
import os
import random
import time
from importlib.metadata import version as dist_version

import neat
from neat.ctrnn import CTRNN
from neat.graphs import required_for_output

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from neat_json import ACTIVATIONS, AGGREGATIONS, genome_to_json, json_to_genome  # noqa: E402

NEAT_VERSION = dist_version("neat-python")
if NEAT_VERSION != "0.92":
    sys.exit("generate.py: needs neat-python 0.92, found %s" % NEAT_VERSION)

SCRIPT = "tests/golden/neat092/generate.py"
CTRNN_SEED = 920001        # random.seed for ctrnn_golden.json
MUTATION_SEED = 920002     # random.seed for mutation_rates.json

# Mutation rates at scale r are BASE * r (the Python float product), set as
# attributes of config.genome_config; these are neat 0.92's attribute names.
RATE_BASE = (
    ("node_add_prob", 0.2),
    ("node_delete_prob", 0.2),
    ("conn_add_prob", 0.2),
    ("conn_delete_prob", 0.2),
    ("weight_mutate_rate", 0.8),
    ("weight_replace_rate", 0.1),
    ("bias_mutate_rate", 0.8),
    ("bias_replace_rate", 0.1),
    ("response_mutate_rate", 0.2),
    ("response_replace_rate", 0.1),
    ("activation_mutate_rate", 0.2),
    ("aggregation_mutate_rate", 0.1),
    ("enabled_mutate_rate", 0.01),
)

# Gain applied by neat's activation functions before their +-60 clamp.
GAIN = {"sigmoid": 5.0, "tanh": 2.5, "sin": 5.0}

# Default CTRNN timing (the original system's).
TAU, ADVANCE, STEP = 0.2, 0.2, 0.2


# --------------------------------------------------------------------------
# neat helpers
# --------------------------------------------------------------------------

def load_config(kind):
    return neat.Config(neat.DefaultGenome, neat.DefaultReproduction,
                       neat.DefaultSpeciesSet, neat.DefaultStagnation,
                       os.path.join(HERE, "config-%s.ini" % kind))


def set_rates(genome_config, r):
    """Set every mutation rate to BASE * r on the genome config."""
    for name, base in RATE_BASE:
        assert hasattr(genome_config, name), name
        setattr(genome_config, name, base * r)


_genome_keys = iter(range(1, 10**9))


def fresh_genome(config):
    """A new genome exactly as a neat population would create it.

    Note: hidden-node keys come from genome_config.node_indexer, which is
    shared by all genomes made with that config, so only the first genome
    gets hidden keys num_outputs.. ; later ones continue the count.
    """
    g = neat.DefaultGenome(next(_genome_keys))
    g.configure_new(config.genome_config)
    return g


def mutate_rounds(genome, config, r, rounds):
    set_rates(config.genome_config, r)
    for _ in range(rounds):
        genome.mutate(config.genome_config)


def scale_up(genome, config):
    """Spread biases/responses/weights over their full ranges (so the
    activations are not all near f(bias))."""
    for ng in genome.nodes.values():
        ng.bias = random.uniform(-1.0, 1.0)
        ng.response = random.uniform(-1.5, 1.5)
    for cg in genome.connections.values():
        cg.weight = random.uniform(-1.0, 1.0)


def enabled_keys(genome):
    return [k for k, c in genome.connections.items() if c.enabled]


def output_relevant(genome, genome_config):
    """Nodes with a path of *enabled* connections to an output (the nodes
    whose values can reach the outputs)."""
    return required_for_output(genome_config.input_keys, genome_config.output_keys,
                               enabled_keys(genome))


# --------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------

SPECIALS = (-1.0, 0.0, 1.0, 4.0)


def make_inputs(k, steps, large=False):
    """A sequence of `steps` input vectors of length k: values in [-1, 4]
    with exact -1.0 / 0.0 sprinkled in, runs of constant vectors, all-zero
    runs; with large=True also +-30 / 25 components (clamp tests)."""

    def value():
        u = random.random()
        if large and u < 0.25:
            return random.choice((30.0, -30.0, 25.0))
        if u < 0.35:
            return random.choice(SPECIALS)
        return random.uniform(-1.0, 4.0)

    seq = [[0.0] * k, [-1.0] * k, [value() for _ in range(k)]]
    while len(seq) < steps:
        u = random.random()
        if u < 0.45:                               # a fresh vector each step
            seq.append([value() for _ in range(k)])
        elif u < 0.80:                             # constant run
            v = [value() for _ in range(k)]
            seq.extend([list(v) for _ in range(random.randint(3, 12))])
        elif u < 0.90:                             # all-zero run
            seq.extend([[0.0] * k for _ in range(random.randint(2, 6))])
        else:                                      # run of exact specials
            v = [random.choice(SPECIALS) for _ in range(k)]
            seq.extend([list(v) for _ in range(random.randint(2, 6))])
    return seq[:steps]


# --------------------------------------------------------------------------
# Running a case
# --------------------------------------------------------------------------

class Coverage:
    """What the evaluated networks exercised (only nodes that can reach an
    output count)."""

    def __init__(self):
        self.pairs = set()          # (activation, aggregation)
        self.arity = set()          # (aggregation, number of enabled inputs)
        self.clamped = {}           # activation -> case names with |gain*z| > 60
        self.maxabs_ties = {}       # case name -> evaluations with a +m/-m tie


def instrument(net, genome, relevant, cov, name):
    """Wrap the net's activation/aggregation callables to record coverage.
    The wrappers return exactly what the originals return."""
    for key, ne in net.node_evals.items():
        if key not in relevant:
            continue
        ng = genome.nodes[key]
        cov.pairs.add((ng.activation, ng.aggregation))
        cov.arity.add((ng.aggregation, len(ne.links)))

        def act(z, f=ne.activation, a=ng.activation):
            if abs(GAIN[a] * z) > 60.0:
                cov.clamped.setdefault(a, set()).add(name)
            return f(z)

        def agg(xs, f=ne.aggregation, a=ng.aggregation):
            if a == "maxabs":
                m = max(abs(x) for x in xs)
                if m > 0 and m in xs and -m in xs:
                    cov.maxabs_ties[name] = cov.maxabs_ties.get(name, 0) + 1
            return f(xs)

        ne.activation, ne.aggregation = act, agg


def simulate(genome, config, inputs, tau, advance, step, hook=None):
    net = CTRNN.create(genome, config, tau)
    if hook:
        hook(net)
    return [net.advance(x, advance, step) for x in inputs]


def run_case(name, config, genome, inputs, cov, tau=TAU, advance=ADVANCE, step=STEP):
    gc = config.genome_config
    outputs = simulate(genome, config, inputs, tau, advance, step)

    # The converter must reproduce the genome exactly: rebuild it from the
    # JSON text and require bit-identical outputs (this run also records
    # coverage through the instrumented callables).
    network = genome_to_json(genome)
    g2 = json_to_genome(json.loads(json.dumps(network)), config)
    assert genome_to_json(g2) == network
    relevant = output_relevant(g2, gc)
    outputs2 = simulate(g2, config, inputs, tau, advance, step,
                        hook=lambda net: instrument(net, g2, relevant, cov, name))
    assert outputs2 == outputs, name

    assert len(inputs) >= 100 and len(inputs) * advance >= 20.0 - 1e-9, name
    assert all(len(x) == gc.num_inputs for x in inputs)
    assert all(len(y) == gc.num_outputs and all(math.isfinite(v) for v in y) for y in outputs)
    # neat 0.92's advance() returns the buffer its last Euler substep *read*
    # (the state before that substep), so with one substep per call the
    # outputs lag one call and the first one is the initial state, 0.0.
    if step >= advance:
        assert outputs[0] == [0.0] * gc.num_outputs, name
    return {"name": name, "num_inputs": gc.num_inputs, "num_outputs": gc.num_outputs,
            "time_constant": tau, "advance_time": advance, "time_step": step,
            "network": network, "inputs": inputs, "outputs": outputs}


def structural_features(genome, genome_config, original_hidden):
    """Which structural situations a genome contains (for the assertions)."""
    outs, ins = set(genome_config.output_keys), set(genome_config.input_keys)
    en = enabled_keys(genome)
    f = set()
    if any(not c.enabled for c in genome.connections.values()):
        f.add("disabled_connection")
    if any(s == t and s not in outs for s, t in en):
        f.add("hidden_self_loop")
    if any(s == t and s in outs for s, t in en):
        f.add("output_self_loop")
    if any(s in ins and t in outs for s, t in en):
        f.add("input_to_output")
    if any(s in outs and t not in outs for s, t in en):
        f.add("output_to_hidden")
    # A cycle of length >= 2 among enabled connections.
    succ = {}
    for s, t in en:
        succ.setdefault(s, set()).add(t)

    def reaches(a, b):
        seen, todo = {a}, [a]
        while todo:
            for n in succ.get(todo.pop(), ()):
                if n == b:
                    return True
                if n not in seen:
                    seen.add(n)
                    todo.append(n)
        return False

    if any(s != t and s not in ins and reaches(t, s) for s, t in en):
        f.add("recurrent_cycle")
    # Every output is reachable from some input pin over enabled connections
    # (otherwise the case's outputs would be constant).
    if all(any(reaches(i, o) for i in ins) for o in outs):
        f.add("inputs_reach_outputs")
    fed = {t for _, t in en}
    if any(k not in fed for k in genome.nodes):
        f.add("node_without_enabled_input")
    # ...whose (constant 0.0) value is still read through an enabled link.
    if any(s not in ins and s not in fed for s, _ in en):
        f.add("unfed_node_as_source")
    hidden = sorted(k for k in genome.nodes if k not in outs)
    if any(b - a > 1 for a, b in zip(hidden, hidden[1:])):
        f.add("hidden_key_gap")
    if set(original_hidden) - set(genome.nodes):
        f.add("node_deleted")
    if set(hidden) - set(original_hidden):
        f.add("node_added")
    return f


MUTATED_3TO1_FEATURES = {
    "disabled_connection", "hidden_self_loop", "output_self_loop", "input_to_output",
    "output_to_hidden", "recurrent_cycle", "node_without_enabled_input",
    "unfed_node_as_source", "hidden_key_gap", "node_deleted", "node_added",
    "inputs_reach_outputs",
}


# --------------------------------------------------------------------------
# Hand-built 3to1 networks (aggregation edge cases)
# --------------------------------------------------------------------------

def node(key, activation="tanh", aggregation="sum", bias=None, response=None):
    return {"key": key,
            "bias": random.uniform(-1.0, 1.0) if bias is None else bias,
            "response": random.choice((-1, 1)) * random.uniform(0.5, 1.5)
            if response is None else response,
            "activation": activation, "aggregation": aggregation}


def conn(source, target, weight=None, enabled=True):
    return {"source": source, "target": target,
            "weight": random.uniform(-1.0, 1.0) if weight is None else weight,
            "enabled": enabled}


def arity_network(aggregation, k):
    """Output 0 uses `aggregation` with exactly k enabled inputs (drawn from
    the inputs, two hidden nodes and its own self-loop) plus one disabled
    connection that must be ignored."""
    sources = [-1, -2, -3, 1, 2, 0]
    random.shuffle(sources)
    used, unused = sources[:k], sources[k:]
    return {
        "nodes": [node(0, random.choice(ACTIVATIONS), aggregation),
                  node(1, "tanh", "sum"), node(2, "sin", "sum")],
        "connections": [conn(-1, 1), conn(-2, 1), conn(-3, 2), conn(2, 2)]
        + [conn(s, 0) for s in used] + [conn(unused[0], 0, enabled=False)],
    }


def maxabs_tie_network(positive_first, in_hidden):
    """Two connections whose weighted inputs are +0.5*x and -0.5*x (the case's
    inputs have x0 == x1): maxabs must pick the first in connection order."""
    pair = [(-1, 0.5), (-2, -0.5)]
    if not positive_first:
        pair.reverse()
    if not in_hidden:
        return {"nodes": [node(0, "tanh", "maxabs", bias=0.1, response=1.0)],
                "connections": [conn(s, 0, w) for s, w in pair]}
    return {"nodes": [node(0, "tanh", "sum", bias=0.1, response=1.0),
                      node(1, "tanh", "maxabs", bias=-0.2, response=1.0)],
            "connections": [conn(s, 1, w) for s, w in pair]
            + [conn(1, 0, 1.0), conn(-3, 0, 0.3)]}


def product_many_network():
    """Output 0 multiplies 7 inputs: 3 input pins, 3 hidden nodes, itself."""
    hidden = [node(1, "tanh", "sum"), node(2, "sin", "mean"), node(3, "sigmoid", "max")]
    conns = [conn(-1, 1), conn(-2, 1), conn(-3, 2), conn(-1, 2), conn(-2, 3), conn(1, 3)]
    conns += [conn(s, 0, random.choice((-1, 1)) * random.uniform(0.6, 1.0))
              for s in (-1, 1, -2, 2, -3, 3, 0)]
    return {"nodes": [node(0, "tanh", "product", response=1.0)] + hidden,
            "connections": conns}


def unfed_network():
    """Nodes 1 (no incoming connection) and 2 (only a disabled one) are never
    evaluated by neat, so they stay 0.0 although their biases are large and
    output 0 reads them; node 3 is ordinary; node 4 has only disabled inputs
    and output 0 reads it through a disabled connection only."""
    return {
        "nodes": [node(0, "tanh", "sum", bias=0.05, response=1.0),
                  node(1, "sigmoid", "sum", bias=0.9, response=1.0),
                  node(2, "tanh", "sum", bias=-0.8, response=1.0),
                  node(3, "tanh", "sum"),
                  node(4, "sin", "sum", bias=0.7)],
        "connections": [conn(-1, 2, 0.9, enabled=False), conn(1, 0, 0.8), conn(2, 0, -0.6),
                        conn(-3, 3), conn(-1, 3), conn(3, 0, 0.5), conn(3, 3),
                        conn(-2, 4, enabled=False), conn(4, 0, enabled=False)],
    }


def output_unfed_network():
    """The output's only incoming connection is disabled: outputs stay 0.0."""
    return {"nodes": [node(0, "sigmoid", "sum", bias=0.5), node(1, "tanh", "sum")],
            "connections": [conn(-1, 1), conn(-2, 1), conn(1, 0, enabled=False), conn(1, 1)]}


# --------------------------------------------------------------------------
# ctrnn_golden.json
# --------------------------------------------------------------------------

def generate_ctrnn(cov):
    random.seed(CTRNN_SEED)
    c3, c45 = load_config("3to1"), load_config("45to15")
    cases = []
    steps3, steps45 = 120, 110

    def add3(name, genome, inputs=None, **timing):
        adv = timing.get("advance", ADVANCE)
        steps = max(steps3, math.ceil(20.0 / adv) + 1)
        inputs = inputs or make_inputs(3, steps)
        cases.append(run_case(name, c3, genome, inputs, cov, **timing))

    def add45(name, genome):
        cases.append(run_case(name, c45, genome, make_inputs(45, steps45), cov))

    # Fresh 3to1 genomes (tanh/sum everywhere, neat's initial values).
    for i in range(5):
        g = fresh_genome(c3)
        assert len(g.connections) == 16 and len(g.nodes) == 4
        add3("fresh_3to1_%d" % i, g)

    # Every activation x aggregation pair, 4 nodes per genome, full ranges.
    pairs = [(a, g) for a in ACTIVATIONS for g in AGGREGATIONS]
    random.shuffle(pairs)
    while len(pairs) % 4:
        pairs.append((random.choice(ACTIVATIONS), random.choice(AGGREGATIONS)))
    for i in range(0, len(pairs), 4):
        g = fresh_genome(c3)
        scale_up(g, c3)
        for ng, (a, ag) in zip(g.nodes.values(), pairs[i:i + 4]):
            ng.activation, ng.aggregation = a, ag
        add3("act_agg_3to1_%d" % (i // 4), g)

    # Clamp cases: |response| = 1.5, large weights and +-30 inputs drive
    # gain*(bias + response*s) past +-60.
    for label, acts in (("sin", ("sin",)), ("mixed", ACTIVATIONS)):
        g = fresh_genome(c3)
        scale_up(g, c3)
        for ng in g.nodes.values():
            ng.response = random.choice((-1.5, 1.5))
            ng.activation = random.choice(acts)
            ng.aggregation = random.choice(("sum", "max", "min", "maxabs", "mean", "median"))
        for cg in g.connections.values():
            cg.weight = random.choice((-1, 1)) * random.uniform(0.5, 1.0)
        add3("clamp_3to1_%s" % label, g, make_inputs(3, steps3, large=True))

    # Heavily mutated 3to1 genomes (r = 1.0, 10..50 rounds).  The first 10
    # are kept; more candidates are drawn (deterministically) only while
    # some structural feature is still missing.
    covered, kept, tries = set(), 0, 0
    while kept < 10 or not MUTATED_3TO1_FEATURES <= covered:
        tries += 1
        assert tries <= 60, "mutated 3to1 features missing: %s" % (MUTATED_3TO1_FEATURES - covered)
        g = fresh_genome(c3)
        original_hidden = [k for k in g.nodes if k not in c3.genome_config.output_keys]
        mutate_rounds(g, c3, 1.0, random.randint(10, 50))
        f = structural_features(g, c3.genome_config, original_hidden)
        if "inputs_reach_outputs" not in f or (kept >= 10 and not (f - covered)):
            continue                              # uninformative / nothing new
        covered |= f
        add3("mutated_3to1_%d" % kept, g)
        kept += 1
    assert MUTATED_3TO1_FEATURES <= covered

    # Hand-built aggregation edge cases.
    for aggregation in ("median", "maxabs"):
        for k in (1, 2, 3, 4):
            g = json_to_genome(arity_network(aggregation, k), c3)
            add3("%s_%d_inputs" % (aggregation, k), g)
    for positive_first in (True, False):
        for in_hidden in (False, True):
            g = json_to_genome(maxabs_tie_network(positive_first, in_hidden), c3)
            inputs = make_inputs(3, steps3)
            for x in inputs:
                x[1] = x[0]                       # x0 == x1: exact |+-0.5 x| tie
            add3("maxabs_tie_%s_first%s" % ("pos" if positive_first else "neg",
                                            "_hidden" if in_hidden else ""), g, inputs)
    add3("product_7_inputs", json_to_genome(product_many_network(), c3))
    add3("unfed_nodes", json_to_genome(unfed_network(), c3))
    add3("output_unfed", json_to_genome(output_unfed_network(), c3))

    # Other time constants / steps (dt/tau != 1 exposes neat 0.92's use of
    # the two-steps-old buffer in the decay term; time_step < advance_time
    # gives several Euler substeps per advance() call).
    for tau, adv, step in ((0.5, 0.2, 0.2), (0.2, 0.2, 0.1), (0.5, 0.2, 0.05), (1.0, 0.3, 0.07)):
        g = fresh_genome(c3)
        mutate_rounds(g, c3, 1.0, random.randint(10, 30))
        scale_up(g, c3)
        add3("timing_tau%g_adv%g_dt%g" % (tau, adv, step), g, tau=tau, advance=adv, step=step)

    # 45to15 genomes: fresh (partial_direct 0.2 -> 687 connections), mutated,
    # and with every node's functions randomized.
    for i in range(4):
        g = fresh_genome(c45)
        assert len(g.connections) == 687 and len(g.nodes) == 60
        add45("fresh_45to15_%d" % i, g)
    for i in range(3):
        g = fresh_genome(c45)
        mutate_rounds(g, c45, 1.0, random.randint(10, 30))
        add45("mutated_45to15_%d" % i, g)
    for i in range(2):
        g = fresh_genome(c45)
        scale_up(g, c45)
        for ng in g.nodes.values():
            ng.activation = random.choice(ACTIVATIONS)
            ng.aggregation = random.choice(AGGREGATIONS)
        add45("act_agg_45to15_%d" % i, g)

    # Coverage assertions.
    missing = {(a, g) for a in ACTIVATIONS for g in AGGREGATIONS} - cov.pairs
    assert not missing, "activation x aggregation not covered: %s" % sorted(missing)
    for aggregation in ("median", "maxabs"):
        for k in (1, 2, 3, 4):
            assert (aggregation, k) in cov.arity, (aggregation, k)
    assert ("product", 7) in cov.arity
    assert any(a == "product" and n > 7 for a, n in cov.arity)
    assert "sin" in cov.clamped, "the +-60 clamp was never reached by a sin node"
    for positive_first in ("pos", "neg"):
        for suffix in ("", "_hidden"):
            assert cov.maxabs_ties.get("maxabs_tie_%s_first%s" % (positive_first, suffix)), \
                "no exact maxabs tie evaluated"
    names = [c["name"] for c in cases]
    assert len(set(names)) == len(names)
    return cases, sorted(covered), tries


# --------------------------------------------------------------------------
# mutation_rates.json
# --------------------------------------------------------------------------

STATS = ("nodes_added", "nodes_deleted", "connections_added", "connections_deleted",
         "weight_changed", "enabled_changed", "bias_changed", "response_changed",
         "activation_changed", "aggregation_changed", "connections_before", "nodes_before")


def diff_networks(before, after):
    """The before/after diff of two network JSONs (see README.md)."""
    bn = {n["key"]: n for n in before["nodes"]}
    an = {n["key"]: n for n in after["nodes"]}
    bc = {(c["source"], c["target"]): c for c in before["connections"]}
    ac = {(c["source"], c["target"]): c for c in after["connections"]}
    nodes_both = bn.keys() & an.keys()
    conns_both = bc.keys() & ac.keys()
    return {
        "nodes_added": len(an.keys() - bn.keys()),
        "nodes_deleted": len(bn.keys() - an.keys()),
        "connections_added": len(ac.keys() - bc.keys()),
        "connections_deleted": len(bc.keys() - ac.keys()),
        "weight_changed": sum(bc[k]["weight"] != ac[k]["weight"] for k in conns_both),
        "enabled_changed": sum(bc[k]["enabled"] != ac[k]["enabled"] for k in conns_both),
        "bias_changed": sum(bn[k]["bias"] != an[k]["bias"] for k in nodes_both),
        "response_changed": sum(bn[k]["response"] != an[k]["response"] for k in nodes_both),
        "activation_changed": sum(bn[k]["activation"] != an[k]["activation"] for k in nodes_both),
        "aggregation_changed": sum(bn[k]["aggregation"] != an[k]["aggregation"]
                                   for k in nodes_both),
        "connections_before": len(bc),
        "nodes_before": len(bn),
    }


def mean_var(xs):
    """Mean and sample variance (n - 1 denominator)."""
    n = len(xs)
    m = math.fsum(xs) / n
    return m, math.fsum((x - m) ** 2 for x in xs) / (n - 1)


def generate_mutation_rates():
    random.seed(MUTATION_SEED)
    configs = {"3to1": load_config("3to1"), "45to15": load_config("45to15")}
    sets = []
    for kind, r, n in (("3to1", 0.08, 20000), ("3to1", 1.0, 20000),
                       ("45to15", 0.16, 2000), ("45to15", 1.0, 2000)):
        config = configs[kind]
        set_rates(config.genome_config, r)
        samples = {s: [] for s in STATS}
        for _ in range(n):
            g = fresh_genome(config)
            before = genome_to_json(g)
            g.mutate(config.genome_config)
            d = diff_networks(before, genome_to_json(g))
            for s in STATS:
                samples[s].append(d[s])
        stats = {}
        for s in STATS:
            m, v = mean_var(samples[s])
            stats[s] = {"mean": m, "var": v}
        sets.append({"kind": kind, "r": r, "n": n, "stats": stats})
    return sets


# --------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------

def _flat(v):
    items = v.values() if isinstance(v, dict) else v
    return not any(isinstance(x, (list, dict)) for x in items)


def dumps(v, level=0):
    """JSON with one line per innermost object/array (nodes, connections,
    input/output rows): diffable, yet compact.  Floats are written as repr,
    which round-trips exactly."""
    if not isinstance(v, (list, dict)) or not v or _flat(v):
        return json.dumps(v, allow_nan=False, separators=(", ", ": "))
    pad, end = " " * (level + 1), " " * level
    if isinstance(v, list):
        body = ",\n".join(pad + dumps(x, level + 1) for x in v)
        return "[\n" + body + "\n" + end + "]"
    body = ",\n".join(pad + json.dumps(k) + ": " + dumps(x, level + 1) for k, x in v.items())
    return "{\n" + body + "\n" + end + "}"


def write_json(path, obj):
    text = dumps(obj) + "\n"
    assert json.loads(text) == obj
    with open(path, "w") as f:
        f.write(text)
    return os.path.getsize(path)


def generator_block(seed):
    return {"neat_python": NEAT_VERSION, "python": sys.version, "script": SCRIPT, "seed": seed}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default=HERE)
    args = ap.parse_args()

    t0 = time.time()
    cov = Coverage()
    cases, features, tries = generate_ctrnn(cov)
    path = os.path.join(args.out_dir, "ctrnn_golden.json")
    size = write_json(path, {"generator": generator_block(CTRNN_SEED), "cases": cases})
    print("%s: %d cases, %d bytes (%.1f s)" % (path, len(cases), size, time.time() - t0))
    print("  mutated 3to1 features covered (%d candidates): %s" % (tries, ", ".join(features)))
    print("  clamp reached by: %s" % {a: sorted(c) for a, c in sorted(cov.clamped.items())})

    t1 = time.time()
    sets = generate_mutation_rates()
    path = os.path.join(args.out_dir, "mutation_rates.json")
    size = write_json(path, {"generator": generator_block(MUTATION_SEED), "sets": sets})
    print("%s: %d sets, %d bytes (%.1f s)" % (path, len(sets), size, time.time() - t1))
    for s in sets:
        print("  %-6s r=%-4g n=%-5d %s" % (s["kind"], s["r"], s["n"], "  ".join(
            "%s=%.4g" % (k, v["mean"]) for k, v in s["stats"].items())))


if __name__ == "__main__":
    main()
