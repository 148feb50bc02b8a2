"""Benchmark of the Python package's evaluation (not a test; docs/python.md has the figures).

For the bodies of `modbots genome random --controller sine --seed 1 --count 100`, with early
stop off (as `modbots-worker bench` times them), each round measures in the order A B C B A, so
that a drift of the machine's speed during the round cancels to first order:

* A: `modbots.evaluate(genomes, threads=1)`: its wall time and the process's CPU time;
* B: `modbots.evaluate(genomes, threads=2)`: its wall time;
* C: `modbots-worker bench --count 100 --seed 1 --controller sine`: its `evaluation_ms_mean`
  (CPU ms of one evaluation, world building included).

A round's thread speed-up is the two A walls over the two B walls; its CPU ratio is the
package's CPU ms per evaluation (both A) over the bench's. It prints every round, and the
median and range of both figures. Build the wheel with `maturin build --release` first, and the
worker from the same commit (`cargo build --release -p modbots-worker`).

    python python/bench/threads.py [--rounds 3] [--worker target/release/modbots-worker]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

import modbots

REPO = pathlib.Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternations (default 3)")
    ap.add_argument("--count", type=int, default=100, help="bodies (default 100)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the bodies (default 1)")
    ap.add_argument("--worker", default=str(REPO / "target/release/modbots-worker"))
    args = ap.parse_args()
    if args.rounds < 1 or args.count < 1:
        sys.exit("--rounds and --count must be at least 1")
    if not os.access(args.worker, os.X_OK):
        sys.exit(f"{args.worker} is not an executable (cargo build --release -p modbots-worker)")

    genomes = [modbots.Genome.random("sine", seed=args.seed, index=k) for k in range(args.count)]
    settings = modbots.Settings(early_stop=False)
    rounds = []

    def timed(threads):
        cpu, wall = time.process_time(), time.perf_counter()
        results = modbots.evaluate(genomes, settings, threads=threads)
        return time.perf_counter() - wall, time.process_time() - cpu, results

    for _ in range(args.rounds):
        wall_a1, cpu_a1, one = timed(1)
        wall_b1, _, two = timed(2)
        bench = json.loads(subprocess.run(
            [args.worker, "bench", "--count", str(args.count), "--seed", str(args.seed),
             "--controller", "sine"], capture_output=True, text=True, check=True).stdout)
        wall_b2, _, _ = timed(2)
        wall_a2, cpu_a2, _ = timed(1)
        assert one == two, "results depend on the number of threads"
        ours_ms = (cpu_a1 + cpu_a2) * 1000 / (2 * args.count)
        rounds.append(dict(
            wall_1_thread_s=[wall_a1, wall_a2],
            wall_2_threads_s=[wall_b1, wall_b2],
            speedup=(wall_a1 + wall_a2) / (wall_b1 + wall_b2),
            cpu_ms_per_evaluation=ours_ms,
            bench_evaluation_ms_mean=bench["evaluation_ms_mean"],
            cpu_ratio=ours_ms / bench["evaluation_ms_mean"],
        ))

    def summary(key):
        values = [r[key] for r in rounds]
        return dict(pairs=values, median=statistics.median(values), range=[min(values), max(values)])

    print(json.dumps(dict(
        modbots=modbots.__version__, count=args.count, seed=args.seed, rounds=rounds,
        speedup=summary("speedup"), cpu_ratio=summary("cpu_ratio"),
        cores=os.cpu_count()), indent=2))


if __name__ == "__main__":
    main()
