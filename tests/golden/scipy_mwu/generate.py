"""Writes scipy's own two-sided Mann-Whitney U results for the cases modbots' statistics are
checked against (master/tests/mann_whitney_golden.rs): exact and asymptotic, with and without
ties, sizes as in the paper (64 runs per group) and smaller.

    python generate.py --out-dir .      # needs scipy==1.16.3 and numpy

The cases come from a seeded generator, so the file is the same on every machine."""

import argparse
import json
import random

import numpy
import scipy
from scipy.stats import mannwhitneyu


def cases():
    rng = random.Random(20221213)
    out = []
    sizes = [(1, 1), (1, 5), (2, 3), (3, 3), (4, 7), (5, 8), (7, 8), (8, 8), (8, 9), (3, 20),
             (9, 9), (10, 12), (20, 20), (30, 25), (64, 64), (64, 10)]
    for n1, n2 in sizes:
        for kind in ("continuous", "rounded", "counts"):
            if kind == "continuous":
                x = [rng.gauss(0.0, 1.0) for _ in range(n1)]
                y = [rng.gauss(0.4, 1.3) for _ in range(n2)]
            elif kind == "rounded":  # fitnesses rounded to 1 decimal: ties
                x = [round(rng.gauss(3.0, 1.0), 1) for _ in range(n1)]
                y = [round(rng.gauss(3.3, 1.0), 1) for _ in range(n2)]
            else:  # expressed module counts: heavy ties
                x = [rng.randint(3, 9) for _ in range(n1)]
                y = [rng.randint(4, 14) for _ in range(n2)]
            res = mannwhitneyu(x, y)  # the defaults: two-sided, method="auto", continuity
            out.append({"x": x, "y": y, "u": float(res.statistic), "p": float(res.pvalue)})
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out-dir", default=".")
    args = ap.parse_args()
    doc = {
        "generator": {"scipy": scipy.__version__, "numpy": numpy.__version__,
                      "call": "scipy.stats.mannwhitneyu(x, y)"},
        "cases": cases(),
    }
    with open(f"{args.out_dir}/mann_whitney.json", "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
