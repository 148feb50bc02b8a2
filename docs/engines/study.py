"""How much do this project's results depend on its engine? Rapier against MuJoCo on the same
bodies, and rapier against itself with the module friction changed by 1 % (docs/engines.md).

Bodies, all with sine controllers:
  * initial: `modbots genome random --controller sine --seed 1 --count 100`;
  * evolved: 10 sine runs of 100 generations (seeds 1-10, `modbots run`), each run's best
    individual of generations 10, 20, ..., 100.

Every body runs the paper's episode (2 s settle, 20 s of control, early stop off) three times:
  * rapier: `modbots-worker eval --trace --early-stop false`;
  * MuJoCo: the body's MJCF export (`modbots genome export --mjcf`) driven by the joint targets
    that rapier's trace wrote (`target_angle`), so the controller is the same signal in both;
  * rapier with module friction 0.606 instead of 0.6 (`modbots-worker eval --module-friction`),
    the scale of the system's own chaos.

For each comparison and each group it reports the Spearman rank correlation of fitness, the
median relative difference |b - a| / a, and how often the better of two robots in one is the
better in the other (pairs tied in either are left out).

    python docs/engines/study.py --work /tmp/engines --out docs/engines/results.json

The runs are kept under --work and reused by a second invocation; everything else is redone.
Needs the MuJoCo venv of bench/mujoco/requirements.txt and the release binaries.
"""

import argparse
import csv
import json
import pathlib
import statistics
import sys

import mujoco
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "bench/mujoco"))
import peer  # noqa: E402  (the peer's episode and its project commands)

FRICTION = 0.6 * 1.01


def evolved(args, work):
    """(label, genome) of each run's best individual of every --every-th generation."""
    csv.field_size_limit(sys.maxsize)
    bodies = []
    for seed in range(1, args.runs + 1):
        run = work / "runs" / f"sine-seed{seed}"
        if not (run / "run.sqlite").exists():
            print(f"running sine seed {seed} ({args.generations} generations)", file=sys.stderr)
            peer.run([args.modbots, "run", "--controller", "sine", "--seed", str(seed),
                      "--generations", str(args.generations), "--out", run])
        table = work / "csv" / f"sine-seed{seed}"
        peer.run([args.modbots, "export", "--csv", table, run])
        best = {}
        with open(table / "individuals.csv", newline="") as f:
            for row in csv.DictReader(f):
                if row["status"] != "ok":
                    continue
                g, fit = int(row["generation"]), float(row["fitness"])
                if g not in best or fit > best[g][0]:
                    best[g] = (fit, row["genome"])
        wanted = range(args.every, args.generations + 1, args.every)
        missing = [g for g in wanted if g not in best]
        if missing:
            sys.exit(f"{run} has no generation {missing[0]} (finish it with modbots resume)")
        bodies += [(f"seed {seed} gen {g}", best[g][1]) for g in wanted]
    return bodies


def rapier(args, genome_file, trace=None, friction=None):
    cmd = [args.worker, "eval", genome_file, "--early-stop", "false"]
    if trace is not None:
        cmd += ["--trace", trace]
    if friction is not None:
        cmd += ["--module-friction", str(friction)]
    return json.loads(peer.run(cmd))


def evaluate(args, s, work, group, label, genome, k):
    g = work / "bodies" / f"{group}-{k}.json"
    g.write_text(genome)
    trace, xml = g.with_suffix(".csv"), g.with_suffix(".xml")
    ours = rapier(args, g, trace=trace)
    other = rapier(args, g, friction=FRICTION)
    peer.run([args.modbots, "genome", "export", g, "--mjcf", xml])
    model = mujoco.MjModel.from_xml_path(str(xml))
    targets = peer.trace_targets(trace, model, s["controller_steps"])
    data = mujoco.MjData(model)
    mj = peer.episode(model, data, peer.Body(None, targets, ours), s)
    warnings = sum(int(data.warning[w].number) for w in range(len(data.warning)))
    return dict(group=group, label=label, expressed=ours["expressed_modules"],
                rapier_status=ours["status"], rapier=ours["fitness"],
                rapier_friction_status=other["status"], rapier_friction=other["fitness"],
                mujoco=mj if np.isfinite(mj) else None, mujoco_warnings=warnings)


def ranks(x):
    """Ranks from 1, ties sharing their mean rank (as scipy.stats.rankdata)."""
    x = np.asarray(x, dtype=float)
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x))
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and x[order[j + 1]] == x[order[i]]:
            j += 1
        r[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return r


def compare(rows, a, b):
    pairs = [(r[a], r[b]) for r in rows if r[a] is not None and r[b] is not None]
    x, y = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    rho = float(np.corrcoef(ranks(x), ranks(y))[0, 1])
    rel = [abs(q - p) / p for p, q in pairs if p > 0]
    concordant = counted = 0
    for i in range(len(x)):
        dx, dy = x[i] - x[i + 1:], y[i] - y[i + 1:]
        keep = (dx != 0) & (dy != 0)
        counted += int(keep.sum())
        concordant += int((np.sign(dx[keep]) == np.sign(dy[keep])).sum())
    # Too few bodies (or no untied pair) leave a figure undefined: None, not a division by 0.
    return dict(bodies=len(pairs), spearman=rho if len(pairs) > 1 else None,
                median_relative_difference=float(np.median(rel)) if rel else None,
                same_better=concordant / counted if counted else None, pairs=counted)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", required=True, help="directory for the runs and bodies (kept)")
    ap.add_argument("--out", help="write the results (every body and the summary) here as JSON")
    ap.add_argument("--initial", type=int, default=100)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--generations", type=int, default=100)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--modbots", default=str(REPO / "target/release/modbots"))
    ap.add_argument("--worker", default=str(REPO / "target/release/modbots-worker"))
    args = ap.parse_args()
    if min(args.initial, args.runs, args.generations, args.every) < 1 or args.every > args.generations:
        sys.exit("--initial, --runs, --generations and --every must be at least 1, --every at most --generations")
    work = pathlib.Path(args.work)
    (work / "bodies").mkdir(parents=True, exist_ok=True)
    s = peer.settings(args.worker)

    initial = peer.run([args.modbots, "genome", "random", "--controller", "sine", "--seed", "1",
                        "--count", str(args.initial)]).splitlines()
    bodies = [("initial", f"genome {k}", g) for k, g in enumerate(initial)]
    bodies += [("evolved", label, g) for label, g in evolved(args, work)]
    rows = [evaluate(args, s, work, group, label, g, k) for k, (group, label, g) in enumerate(bodies)]

    summary = {}
    for group in ("initial", "evolved", "all"):
        sel = [r for r in rows if group == "all" or r["group"] == group]
        summary[group] = dict(
            bodies=len(sel),
            rapier_failed=sum(r["rapier_status"] != "ok" for r in sel),
            mujoco_not_finite=sum(r["mujoco"] is None for r in sel),
            mujoco_warnings=sum(r["mujoco_warnings"] > 0 for r in sel),
            rapier_median=statistics.median(r["rapier"] for r in sel if r["rapier"] is not None),
            mujoco_median=statistics.median(r["mujoco"] for r in sel if r["mujoco"] is not None),
            mujoco=compare(sel, "rapier", "mujoco"),
            friction=compare(sel, "rapier", "rapier_friction"),
        )
    result = dict(mujoco=mujoco.__version__, module_friction=FRICTION, settings=s,
                  runs=args.runs, generations=args.generations, every=args.every,
                  summary=summary, bodies=rows)
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print("| group | comparison | bodies | Spearman | median relative difference | same better |")
    print("|---|---|---|---|---|---|")
    for group, v in summary.items():
        for name, key in (("rapier vs MuJoCo", "mujoco"), ("rapier vs rapier, friction +1 %", "friction")):
            c = v[key]
            cell = lambda x, scale, unit, digits: "—" if x is None else f"{scale * x:.{digits}f}{unit}"
            print(f"| {group} | {name} | {c['bodies']} | {cell(c['spearman'], 1, '', 3)} | "
                  f"{cell(c['median_relative_difference'], 100, ' %', 1)} | "
                  f"{cell(c['same_better'], 100, ' %', 1)} |")


if __name__ == "__main__":
    main()
