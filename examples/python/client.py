#!/usr/bin/env python3
"""A small client of the modbots experiment service (`modbots serve`).

It generates its gRPC stubs from the repository's proto/ with grpcio-tools, submits a tiny
experiment, watches it to the end (resuming the stream if it breaks) and prints the best
fitness. Run it against a service:

    modbots serve &
    python3 -m venv venv && venv/bin/pip install -r examples/python/requirements.txt
    venv/bin/python examples/python/client.py --server 127.0.0.1:50051

The token, if the service has one, comes from --token-file or MODBOTS_TOKEN.
"""

import argparse
import hashlib
import os
import pathlib
import sys
import tempfile
import time

import grpc
from grpc_tools import protoc

PROTO_ROOT = pathlib.Path(__file__).resolve().parents[2] / "proto"
FINAL = {"EXPERIMENT_STATE_FINISHED", "EXPERIMENT_STATE_CANCELLED", "EXPERIMENT_STATE_FAILED"}


def load_stubs():
    """Compiles experiments.proto into a temporary directory and imports the modules."""
    out = tempfile.mkdtemp(prefix="modbots-stubs-")
    status = protoc.main([
        "grpc_tools.protoc",
        f"-I{PROTO_ROOT}",
        f"--python_out={out}",
        f"--grpc_python_out={out}",
        str(PROTO_ROOT / "modbots" / "v1" / "experiments.proto"),
    ])
    if status != 0:
        sys.exit(f"protoc failed on {PROTO_ROOT}/modbots/v1/experiments.proto")
    sys.path.insert(0, out)
    from modbots.v1 import experiments_pb2, experiments_pb2_grpc  # noqa: E402

    return experiments_pb2, experiments_pb2_grpc


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--server", default=os.environ.get("MODBOTS_SERVER", "127.0.0.1:50051"))
    p.add_argument("--token-file")
    p.add_argument("--controller", default="sine")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--population", type=int, default=6)
    p.add_argument("--generations", type=int, default=3)
    args = p.parse_args()

    pb, rpc = load_stubs()
    token = None
    if args.token_file:
        token = pathlib.Path(args.token_file).read_text().strip()
    elif os.environ.get("MODBOTS_TOKEN"):
        token = os.environ["MODBOTS_TOKEN"].strip()
    metadata = [("authorization", f"Bearer {token}")] if token else []

    spec = (
        f'controller = "{args.controller}"\nseed = {args.seed}\n'
        f"population = {args.population}\ngenerations = {args.generations}\n"
    )
    # The request id is a hash of the spec: a retried submit finds the same experiment.
    request_id = "py-" + hashlib.sha256(spec.encode()).hexdigest()[:32]

    channel = grpc.insecure_channel(args.server)
    stub = rpc.ExperimentsStub(channel)
    reply = stub.Submit(
        pb.SubmitRequest(request_id=request_id, config_toml=spec, name="python example"),
        metadata=metadata,
        timeout=30,
    )
    print(f"experiment {reply.id} ({'created' if reply.created else 'already submitted'})",
          flush=True)

    next_generation = 0
    state = None
    for attempt in range(30):
        try:
            events = stub.Watch(
                pb.WatchRequest(id=reply.id, from_generation=next_generation),
                metadata=metadata,
            )
            for event in events:
                if event.HasField("generation"):
                    g = event.generation
                    next_generation = g.generation + 1
                    best = g.best_so_far if g.HasField("best_so_far") else float("nan")
                    print(f"generation {g.generation}: best so far {best!r}", flush=True)
                else:
                    state = pb.ExperimentState.Name(event.status.state)
                    if state in FINAL:
                        break
            if state in FINAL:
                break
        except grpc.RpcError as e:
            if e.code() not in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.UNKNOWN):
                raise
        time.sleep(1)

    status = stub.Get(pb.GetRequest(id=reply.id), metadata=metadata, timeout=30)
    if pb.ExperimentState.Name(status.state) != "EXPERIMENT_STATE_FINISHED":
        sys.exit(f"experiment {reply.id} ended {pb.ExperimentState.Name(status.state)}: "
                 f"{status.error}")
    print(f"best fitness {status.best_fitness!r}")


if __name__ == "__main__":
    main()
