#!/usr/bin/env python3
"""Times `modbots export` and `modbots report` on one run stored two ways: as OLD wrote it,
read by OLD, and either migrated by NEW or (with --new-run) as NEW wrote the same run, read by
NEW. The two alternate for ROUNDS rounds, the order swapping every round (this machine drifts
by tens of per cent within minutes); every pair, its ratio and the medians are printed, for
wall time and for CPU time (user + system).

    bench/store_read.py OLD_MODBOTS NEW_MODBOTS RUN_DIR [--new-run NEW_RUN_DIR] [--rounds 5]

RUN_DIR is a finished run written by OLD (it is copied, never modified), e.g.
`OLD_MODBOTS run --controller centralized --seed 1 --generations 100 --out RUN_DIR`;
NEW_RUN_DIR the same command's run written by NEW (also copied). Used for schema version 2
against 1 (OLD a build before version 2, e.g. commit 93de38d, and the migrated copy) and for
version 3 against 2 (OLD the build of commit ff935b8, and NEW's own run).
"""

import argparse
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(cmd, out):
    """Wall and CPU seconds of one command. Each starts after `sync`, so that no output of an
    earlier command is still being written back (which would slow whichever ran next)."""
    shutil.rmtree(out, ignore_errors=True)
    subprocess.run(["sync"], check=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed: {done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("run", type=Path)
    p.add_argument("--new-run", type=Path, help="the same run written by NEW, read as it is")
    p.add_argument("--rounds", type=int, default=5)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        v1, v2 = scratch / "old", scratch / "new"
        shutil.copytree(a.run, v1)
        if a.new_run is None:
            shutil.copytree(a.run, v2)
            subprocess.run([a.new, "migrate", v2], check=True)
        else:
            shutil.copytree(a.new_run, v2)
        size = lambda d: (d / "run.sqlite").stat().st_size
        print(f"store: old {size(v1)} bytes, new {size(v2)} bytes")
        commands = {
            "export": lambda exe, d, out: [exe, "export", d, "--csv", out],
            "report": lambda exe, d, out: [exe, "report", d, "--out", out],
        }
        for name, cmd in commands.items():
            walls, cpus = [], []
            for r in range(1, a.rounds + 1):
                out = scratch / name
                sides = [("old", a.old, v1), ("new", a.new, v2)]
                if r % 2 == 0:
                    sides.reverse()
                t = {side: timed(cmd(exe, d, out), out) for side, exe, d in sides}
                (ow, oc), (nw, nc) = t["old"], t["new"]
                walls.append(nw / ow)
                cpus.append(nc / oc)
                print(
                    f"{name} round {r} ({sides[0][0]} first): wall old {ow:.3f} s new {nw:.3f} s "
                    f"new/old {nw / ow:.3f}; CPU old {oc:.3f} s new {nc:.3f} s new/old {nc / oc:.3f}"
                )
            for what, ratios in (("wall", walls), ("CPU", cpus)):
                print(
                    f"{name} {what}: new/old from {min(ratios):.3f} to {max(ratios):.3f}, "
                    f"median {statistics.median(ratios):.3f}"
                )


if __name__ == "__main__":
    main()
