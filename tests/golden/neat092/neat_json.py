"""Converter between a neat-python 0.92 ``DefaultGenome`` and the project's
network JSON.

The network JSON (exactly these fields, nothing else)::

    {"nodes": [{"key": 0, "bias": 0.1, "response": -0.2,
                "activation": "tanh", "aggregation": "sum"}, ...],
     "connections": [{"source": -1, "target": 3, "weight": 0.5,
                      "enabled": true}, ...]}

* ``nodes`` lists every node gene in ``genome.nodes`` iteration order.
* ``connections`` lists every connection gene (enabled or not) in
  ``genome.connections`` iteration order.  That order matters: neat's CTRNN
  aggregates a node's inputs in this order (float ``sum`` is not associative,
  and ``maxabs`` breaks ties by taking the first).
* ``source``/``target`` are ``key[0]``/``key[1]`` of the connection gene;
  input pin ``-(i+1)`` carries input ``i``, outputs are ``0..m-1``.

Both directions keep the order, so ``json_to_genome(genome_to_json(g))``
evaluates identically to ``g``.
"""

from neat.genes import DefaultConnectionGene, DefaultNodeGene
from neat.genome import DefaultGenome

#: Activation / aggregation names the project supports.
ACTIVATIONS = ("sin", "tanh", "sigmoid")
AGGREGATIONS = ("sum", "product", "min", "max", "mean", "median", "maxabs")

_NODE_FIELDS = ("key", "bias", "response", "activation", "aggregation")
_CONN_FIELDS = ("source", "target", "weight", "enabled")


def genome_to_json(genome):
    """Serialize a ``DefaultGenome`` into the project's network JSON (a dict)."""
    nodes = []
    for key, ng in genome.nodes.items():
        assert key == ng.key
        if ng.activation not in ACTIVATIONS:
            raise ValueError("node %r: unsupported activation %r" % (key, ng.activation))
        if ng.aggregation not in AGGREGATIONS:
            raise ValueError("node %r: unsupported aggregation %r" % (key, ng.aggregation))
        nodes.append({
            "key": int(key),
            "bias": float(ng.bias),
            "response": float(ng.response),
            "activation": ng.activation,
            "aggregation": ng.aggregation,
        })
    connections = []
    for key, cg in genome.connections.items():
        assert key == cg.key
        source, target = key
        connections.append({
            "source": int(source),
            "target": int(target),
            "weight": float(cg.weight),
            "enabled": bool(cg.enabled),
        })
    return {"nodes": nodes, "connections": connections}


def json_to_genome(d, config, key=0):
    """Build a ``DefaultGenome`` from the project's network JSON.

    ``config`` is a ``neat.Config`` or its ``genome_config``.  Gene insertion
    order follows the JSON lists.  Only structural sanity is checked (known
    fields, known function names, unique keys, targets that are nodes,
    sources that are nodes or input pins); neat's own invariants (e.g. no
    output->output connections from mutation) are not enforced.
    """
    genome_config = getattr(config, "genome_config", config)
    input_keys = set(genome_config.input_keys)
    if set(d) != {"nodes", "connections"}:
        raise ValueError("network JSON must have exactly 'nodes' and 'connections', got %r"
                         % sorted(d))

    genome = DefaultGenome(key)
    for n in d["nodes"]:
        if set(n) != set(_NODE_FIELDS):
            raise ValueError("node fields must be %r, got %r" % (_NODE_FIELDS, sorted(n)))
        k = n["key"]
        if not isinstance(k, int) or isinstance(k, bool) or k < 0:
            raise ValueError("bad node key %r" % (k,))
        if k in genome.nodes:
            raise ValueError("duplicate node key %r" % k)
        if n["activation"] not in ACTIVATIONS:
            raise ValueError("node %r: unsupported activation %r" % (k, n["activation"]))
        if n["aggregation"] not in AGGREGATIONS:
            raise ValueError("node %r: unsupported aggregation %r" % (k, n["aggregation"]))
        ng = DefaultNodeGene(k)
        ng.bias = float(n["bias"])
        ng.response = float(n["response"])
        ng.activation = n["activation"]
        ng.aggregation = n["aggregation"]
        genome.nodes[k] = ng
    for o in genome_config.output_keys:
        if o not in genome.nodes:
            raise ValueError("output node %r missing" % o)

    for c in d["connections"]:
        if set(c) != set(_CONN_FIELDS):
            raise ValueError("connection fields must be %r, got %r" % (_CONN_FIELDS, sorted(c)))
        s, t = c["source"], c["target"]
        if s not in genome.nodes and s not in input_keys:
            raise ValueError("connection source %r is neither a node nor an input pin" % s)
        if t not in genome.nodes:
            raise ValueError("connection target %r is not a node" % t)
        if (s, t) in genome.connections:
            raise ValueError("duplicate connection %r" % ((s, t),))
        if not isinstance(c["enabled"], bool):
            raise ValueError("connection %r: enabled must be a bool" % ((s, t),))
        cg = DefaultConnectionGene((s, t))
        cg.weight = float(c["weight"])
        cg.enabled = c["enabled"]
        genome.connections[(s, t)] = cg
    return genome
