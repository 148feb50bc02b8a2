#!/usr/bin/env python3
"""Analyse a stored run with the modbots Python package (`pip install ./python`).

It opens a run directory read-only, plots the best-so-far and per-generation best fitness and
the mean genome and expressed module counts per generation with matplotlib, and evaluates the
run's best genome again with the run's own settings, which must give its stored result bit for
bit (exit status 1 if not):

    modbots run --generations 20 --out runs/try
    python3 -m venv venv && venv/bin/pip install ./python matplotlib pandas
    venv/bin/python examples/python/analyze_run.py runs/try --out try.png
"""

import argparse
import sys

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt

import modbots


def main() -> int:
    ap = argparse.ArgumentParser(description="Plot a stored run and re-evaluate its best genome.")
    ap.add_argument("run", help="the run directory (holding run.sqlite)")
    ap.add_argument("--out", default="run.png", help="the figure to write (default run.png)")
    args = ap.parse_args()

    with modbots.open_run(args.run) as run:
        config = run.config
        gens = run.generations()
        best = run.best()
        settings = modbots.Settings.from_toml(run.config_toml)

    fig, (fitness, modules) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    fitness.plot(gens["generation"], gens["best_so_far"], label="best so far")
    fitness.plot(gens["generation"], gens["max"], label="generation's best", alpha=0.6)
    fitness.plot(gens["generation"], gens["mean"], label="mean", alpha=0.6)
    fitness.set_ylabel("fitness (distance)")
    fitness.legend()
    modules.plot(gens["generation"], gens["mean_genome_modules"], label="genome")
    modules.plot(gens["generation"], gens["mean_expressed_modules"], label="expressed")
    modules.set_xlabel("generation")
    modules.set_ylabel("mean modules")
    modules.legend()
    fig.suptitle(f"{config['controller']}, seed {config['seed']}: {args.run}")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")

    if best is None:
        print("no individual has a fitness")
        return 0
    [again] = modbots.evaluate([best.genome], settings)
    stored = best.evaluation
    same = (again.status, again.fitness, again.expressed, again.stop_time) == (
        stored.status, stored.fitness, stored.expressed, stored.stop_time)
    print(f"best: generation {best.generation}, individual {best.index}, "
          f"{best.genome.module_count} modules ({again.expressed_modules} expressed)")
    print(f"stored fitness {stored.fitness!r}, evaluated again {again.fitness!r}: "
          f"{'identical' if same else 'DIFFERENT'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
