"""Stored runs from Python equal `modbots export` row for row; the best individual is the
store's and replays as `modbots replay` does; a store held by a running master is refused."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import time

import pandas as pd
import pytest

import modbots
from conftest import CONTROLLERS, binary, modbots as cli


def exported(run_dir, tmp_path):
    out = tmp_path / "csv"
    cli("export", str(run_dir), "--csv", str(out))
    tables = {}
    for name in ["generations", "individuals"]:
        with open(out / f"{name}.csv", newline="") as f:
            tables[name] = list(csv.DictReader(f))
    return tables


def same(value, text: str) -> bool:
    """A DataFrame cell against the CSV's text of it (floats at full precision)."""
    if text == "":
        return value == "" if isinstance(value, str) else bool(pd.isna(value))
    if isinstance(value, str):
        return value == text
    return float(value) == float(text)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_run_opened_from_python_equals_modbots_export_row_for_row(controller, runs, tmp_path):
    tables = exported(runs[controller], tmp_path)
    with modbots.open_run(runs[controller]) as run:
        for name, frame in [("generations", run.generations()), ("individuals", run.individuals())]:
            rows = tables[name]
            assert list(frame.columns) == list(rows[0]), name
            assert len(frame) == len(rows) == {"generations": 4, "individuals": 24}[name]
            for k, row in enumerate(rows):
                cells = frame.iloc[k]
                for column, text in row.items():
                    assert same(cells[column], text), (name, k, column, cells[column], text)
        # One generation, and without genomes.
        one = run.individuals(2, genomes=False)
        assert "genome" not in one.columns and list(one["generation"]) == [2] * 6
        assert list(one["fitness"]) == list(run.individuals()["fitness"][12:18])


@pytest.mark.parametrize("controller", ["sine", "copy"])
def test_the_config_and_the_best_individuals_are_the_store_s(controller, runs, tmp_path):
    with modbots.Run(runs[controller]) as run:
        config = run.config
        assert (config["controller"], config["population"], config["generations"]) == (
            controller, 6, 3)
        assert config["eval"]["controller_steps"] == 15
        assert run.meta("outcome") == "finished" and run.last_generation == 3
        settings = modbots.Settings.from_toml(run.config_toml)
        assert settings.controller_steps == 15
        individuals = run.individuals()
        for g in range(4):
            best = run.best(g)
            rows = individuals[individuals["generation"] == g]
            top = rows["fitness"].max()
            assert best.evaluation.fitness == top
            assert best.index == int(rows[rows["fitness"] == top]["index"].min())
            assert best.genome.to_json() == rows[rows["index"] == best.index]["genome"].iloc[0]
        gens = run.generations()
        overall = run.best()
        last = gens.iloc[-1]
        assert (overall.generation, overall.index) == (
            int(last["best_so_far_generation"]), int(last["best_so_far_index"]))
        assert overall.evaluation.fitness == last["best_so_far"]
        assert run.best_genome() == overall.genome
        # The stored genome evaluates again to its stored result, as `modbots replay` checks.
        [again] = modbots.evaluate([overall.genome], settings)
        stored = overall.evaluation
        assert (again.status, again.fitness, again.expressed, again.stop_time,
                again.early_stopped) == (stored.status, stored.fitness, stored.expressed,
                                         stored.stop_time, stored.early_stopped)
        # And its episode is replay's, frame for frame.
        glb = tmp_path / "replay.glb"
        cli("replay", str(runs[controller]), "--generation", str(overall.generation),
            "--individual", str(overall.index), "--gltf", str(glb))
        modbots.write_gltf(overall.genome, tmp_path / "ours.glb", settings)
        assert (tmp_path / "ours.glb").read_bytes() == glb.read_bytes()
        assert run.individual(99, 0) is None


def test_missing_stores_and_closed_runs_raise_store_error(tmp_path):
    with pytest.raises(modbots.StoreError, match="holds no run"):
        modbots.open_run(tmp_path)
    (tmp_path / "run.sqlite").write_text("not a database")
    with pytest.raises(modbots.StoreError, match="not a readable modbots run store"):
        modbots.open_run(tmp_path)


def test_closed_run_raises_store_error(runs):
    run = modbots.open_run(runs["sine"])
    run.close()
    with pytest.raises(modbots.StoreError, match="closed"):
        run.generations()


def test_a_store_held_by_a_running_master_is_refused_clearly(tmp_path):
    config = tmp_path / "long.toml"
    config.write_text('controller = "sine"\nseed = 1\npopulation = 50\ngenerations = 500\n')
    out = tmp_path / "run"
    master = subprocess.Popen([binary("modbots"), "run", "--config", str(config), "--threads", "1",
                               "--out", str(out)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while not (out / "run.sqlite").exists():
            assert master.poll() is None, master.stderr.read()
            assert time.monotonic() < deadline, "the master made no store in 60 s"
            time.sleep(0.05)
        time.sleep(0.5)
        with pytest.raises(modbots.StoreInUseError, match="in use by a running master"):
            modbots.open_run(out)
    finally:
        master.terminate()
        master.wait(timeout=60)
    # Once it has stopped, the run opens.
    with modbots.open_run(out) as run:
        assert run.meta("outcome") == "interrupted"


def test_the_analysis_example_plots_a_run_and_reproduces_its_best(runs, tmp_path):
    import sys
    from conftest import REPO
    out = tmp_path / "run.png"
    done = subprocess.run([sys.executable, str(REPO / "examples/python/analyze_run.py"),
                           str(runs["centralized"]), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "identical" in done.stdout and "DIFFERENT" not in done.stdout, done.stdout
