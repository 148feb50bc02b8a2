"""The MuJoCo peer of `modbots-worker bench`: the same bodies, drive, limits and timing in MuJoCo.

Body i is initial genome i of the seed (`modbots genome random`), as in `modbots-worker bench`.
Each is built from the project's own MJCF export (`modbots genome export --mjcf`, see
docs/export.md), so the boxes, masses, hinges, limits, drives, floor and friction are the
worker's. The drive is the worker's own: each hinge's target at each control step is the
`target_angle` that `modbots-worker eval --trace --early-stop false` wrote for it, held for the
control step (0 during the settle), so no controller is implemented twice. The episode is the
paper's: 2 s settle and 20 s of control, at the settings' time step.

Only the episode is timed (in CPU time of this thread); building the model is timed
separately, and preparing the bodies (export, traces) is not timed at all. The figure to
compare is `episodes_per_core_second`, as `modbots-worker bench` reports it:

    python bench/mujoco/peer.py --count 100 --seed 1                    # one measurement
    python bench/mujoco/peer.py --count 100 --seed 1 --alternate 3      # peer, ours, peer, ...

With `--alternate K` it runs the peer K + 1 times and `modbots-worker bench` K times between
them, and reports each pair: ours ÷ the mean of the two peer figures around it
(docs/simulation.md, "Measuring against MuJoCo").
"""

import argparse
import csv
import io
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib

import mujoco
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]


def run(cmd, **kw):
    """Runs a command of the project; its failure is this script's, with its message."""
    out = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if out.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({out.returncode}): {out.stderr.strip()}")
    return out.stdout


def settings(worker):
    """The worker's default evaluation settings (the paper's), as it resolves them."""
    return tomllib.loads(run([worker, "settings"]))["eval"]


class Body:
    """One body: its MJCF, the actuators' order and the targets for every control step."""

    def __init__(self, mjcf, targets, rapier):
        self.mjcf = mjcf
        self.targets = targets
        self.rapier = rapier


def prepare(args, eval_settings, workdir):
    """Exports every body and records its targets (not timed)."""
    genomes = run([
        args.modbots, "genome", "random", "--controller", args.controller,
        "--seed", str(args.seed), "--count", str(args.count),
    ]).splitlines()
    bodies = []
    for k, genome in enumerate(genomes):
        g = workdir / f"g{k}.json"
        g.write_text(genome)
        xml, trace = workdir / f"g{k}.xml", workdir / f"g{k}.csv"
        run([args.modbots, "genome", "export", g, "--mjcf", xml])
        result = json.loads(run([args.worker, "eval", g, "--trace", trace, "--early-stop", "false"]))
        # A `failed` episode (the health guard) is still timed by the worker's bench; its
        # trace ends where the guard stopped it, and the targets after that stay 0.
        model = mujoco.MjModel.from_xml_path(str(xml))
        targets = trace_targets(trace, model, eval_settings["controller_steps"])
        bodies.append(Body(xml.read_text(), targets, result))
    return bodies


def trace_targets(trace, model, steps):
    """The hinge targets of a worker trace (`target_angle` from step 1 on), one row per
    control step and one column per actuator of `model` (actuator `m{i}_hinge` for module i)."""
    order = {model.actuator(a).name: a for a in range(model.nu)}
    targets = np.zeros((steps, model.nu))
    for row in csv.DictReader(io.StringIO(pathlib.Path(trace).read_text())):
        step = int(row["step"])
        if step >= 1:
            targets[step - 1, order[f"m{row['module']}_hinge"]] = float(row["target_angle"])
    return targets


def episode(model, data, body, s):
    """One episode: the settle with every target 0, then each control step's targets. Returns
    the planar distance of the root's hinge point (the worker's fitness point)."""
    k = s["physics_steps_per_control"]
    mujoco.mj_resetData(model, data)
    data.ctrl[:] = 0.0
    for _ in range(s["settle_steps"]):
        mujoco.mj_step(model, data, nstep=k)
    root = model.body("m0_distal").id
    start = data.xpos[root, [0, 2]].copy()
    for targets in body.targets:
        data.ctrl[:] = targets
        mujoco.mj_step(model, data, nstep=k)
    end = data.xpos[root, [0, 2]]
    return float(np.hypot(*(end - start)))


def percentile(values, p):
    values = sorted(values)
    return float(np.percentile(values, p, method="linear"))


def measure(bodies, s, repeats):
    """Times every body's episode `repeats` times; the figures are over bodies (each body's
    median over its repeats), as `modbots-worker bench` gives them."""
    episode_ms, build_ms, fitness, warnings = [], [], [], 0
    for body in bodies:
        c0 = time.thread_time()
        model = mujoco.MjModel.from_xml_string(body.mjcf)
        data = mujoco.MjData(model)
        build_ms.append((time.thread_time() - c0) * 1e3)
        cpu = []
        for _ in range(repeats):
            c0 = time.thread_time()
            fit = episode(model, data, body, s)
            cpu.append((time.thread_time() - c0) * 1e3)
        episode_ms.append(statistics.median(cpu))
        fitness.append(fit)
        warnings += sum(int(data.warning[w].number) for w in range(len(data.warning)))
    median = statistics.median(episode_ms)
    return dict(
        episodes_per_core_second=1e3 / median,
        episode_ms_median=median,
        episode_ms_p90=percentile(episode_ms, 90),
        build_ms_median=statistics.median(build_ms),
        count=len(bodies),
        repeats=repeats,
        warnings=warnings,
        fitness_median=statistics.median(fitness),
    )


def ours(args):
    """`modbots-worker bench` on the same bodies: its JSON line."""
    return json.loads(run([
        args.worker, "bench", "--count", str(args.count), "--seed", str(args.seed),
        "--controller", args.controller, *args.ours_arg,
    ]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100, help="bodies (default 100)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the bodies (default 1)")
    ap.add_argument("--controller", default="sine", help="controller of the bodies (default sine)")
    ap.add_argument("--repeats", type=int, default=1, help="timed episodes per body (default 1)")
    ap.add_argument("--alternate", type=int, default=0, metavar="K",
                    help="alternate K runs of modbots-worker bench with K + 1 of the peer")
    ap.add_argument("--modbots", default=str(REPO / "target/release/modbots"))
    ap.add_argument("--worker", default=str(REPO / "target/release/modbots-worker"))
    ap.add_argument("--ours-arg", action="append", default=[], metavar="ARG",
                    help="pass ARG to modbots-worker bench (repeatable), e.g. --ours-arg=--model-version=1 "
                         "for model version 1's solver (docs/simulation.md)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()
    if args.count < 1 or args.repeats < 1 or args.alternate < 0:
        sys.exit("--count and --repeats must be at least 1, --alternate at least 0")
    for binary in (args.modbots, args.worker):
        if not os.access(binary, os.X_OK):
            sys.exit(f"{binary} is not an executable (cargo build --release first, or name it)")

    s = settings(args.worker)
    with tempfile.TemporaryDirectory() as tmp:
        bodies = prepare(args, s, pathlib.Path(tmp))
    report = dict(
        mujoco=mujoco.__version__, python=platform.python_version(), machine=platform.machine(),
        controller=args.controller, seed=args.seed,
        expressed_mean=float(statistics.mean(len(b.targets[0]) for b in bodies)),
        rapier_failed=sum(1 for b in bodies if b.rapier["status"] != "ok"),
        rapier_fitness_median=statistics.median(
            b.rapier["fitness"] for b in bodies if b.rapier["fitness"] is not None),
    )
    if args.alternate == 0:
        report["peer"] = measure(bodies, s, args.repeats)
    else:
        peers, runs, pairs = [measure(bodies, s, args.repeats)], [], []
        for _ in range(args.alternate):
            runs.append(ours(args))
            peers.append(measure(bodies, s, args.repeats))
            around = (peers[-2]["episodes_per_core_second"] + peers[-1]["episodes_per_core_second"]) / 2
            pairs.append(runs[-1]["episodes_per_core_second"] / around)
        report.update(
            peer_runs=peers, ours_runs=runs, pairs=pairs,
            pair_median=statistics.median(pairs), pair_min=min(pairs), pair_max=max(pairs),
        )
    text = json.dumps(report)
    print(text)
    if args.out:
        pathlib.Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
