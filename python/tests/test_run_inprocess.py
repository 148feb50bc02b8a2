"""Runs started from Python are `modbots run`'s: the same individuals, the same refusals; Ctrl-C
stops one cleanly (KeyboardInterrupt, the store interrupted) and resume finishes it exactly."""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys

import pandas.testing
import pytest

import modbots
from conftest import SMALL_RUN


def same_runs(a, b):
    with modbots.open_run(a) as x, modbots.open_run(b) as y:
        pandas.testing.assert_frame_equal(x.individuals(), y.individuals())
        pandas.testing.assert_frame_equal(x.generations(), y.generations())


def test_a_run_from_python_is_modbots_run_s(runs, tmp_path):
    rows = []
    config = SMALL_RUN.format(controller="copy", seed=10)  # the runs fixture's copy run
    summary = modbots.run(tmp_path / "run", config, threads=1, progress=rows.append)
    assert [r["generation"] for r in rows] == [0, 1, 2, 3]
    assert summary["generations_run"] == 4 and summary["resumed_after"] is None
    with modbots.open_run(tmp_path / "run") as run:
        assert rows == run.generations().astype(object).where(
            run.generations().notna(), None).to_dict("records")
        best = run.best()
        assert summary["best"] == (best.generation, best.index, best.evaluation.fitness)
        assert run.meta("outcome") == "finished"
    same_runs(tmp_path / "run", runs["copy"])
    # The run index beside the directory lists it, as for `modbots run`.
    assert (tmp_path / "index.sqlite").exists()


def test_a_directory_holding_a_run_is_refused(runs, tmp_path):
    config = SMALL_RUN.format(controller="sine", seed=7)
    with pytest.raises(ValueError, match="already holds this run \\(finished"):
        modbots.run(runs["sine"], config)
    with pytest.raises(ValueError, match="already holds a different run(.|\\n)*seed"):
        modbots.run(runs["sine"], config.replace("seed = 7", "seed = 8"))
    with pytest.raises(ValueError, match="population"):
        modbots.run(tmp_path / "r", config, population=0)
    with pytest.raises(ValueError, match="sinus"):
        modbots.run(tmp_path / "r", controller="sinus")
    with pytest.raises(ValueError, match="holds no run to resume"):
        modbots.resume(tmp_path / "nothing")
    path = tmp_path / "bad.toml"
    path.write_text("controller = 'sine'\npopulaton = 5\n")
    with pytest.raises(ValueError, match="bad.toml(.|\\n)*populaton"):
        modbots.run(tmp_path / "r", path)
    # Overrides as the flags give them, on a file.
    path.write_text(config)
    summary = modbots.run(tmp_path / "r", path, generations=1, population=4, threads=2)
    with modbots.open_run(tmp_path / "r") as run:
        assert (run.config["generations"], run.config["population"]) == (1, 4)
        assert summary["generations_run"] == 2


def test_an_exception_in_progress_stops_the_run_and_resume_finishes_it(runs, tmp_path):
    def fail_at_two(row):
        if row["generation"] == 2:
            raise RuntimeError("enough")

    config = SMALL_RUN.format(controller="sine", seed=7)
    with pytest.raises(RuntimeError, match="enough"):
        modbots.run(tmp_path / "run", config, threads=2, progress=fail_at_two)
    with modbots.open_run(tmp_path / "run") as run:
        assert run.meta("outcome") == "interrupted"
        assert run.last_generation in (2, 3)
    summary = modbots.resume(tmp_path / "run", threads=1)
    assert summary["resumed_after"] in (2, 3)
    same_runs(tmp_path / "run", runs["sine"])


INTERRUPTED = """
import signal, sys, modbots
# Python leaves SIGINT ignored if it started so (a background job of a script, as CI may be):
# the handler an interactive Python has.
signal.signal(signal.SIGINT, signal.default_int_handler)
config = sys.argv[2]
def progress(row):
    print("generation", row["generation"], flush=True)
try:
    modbots.run(sys.argv[1], config, generations=40, threads=1, progress=progress)
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(0)
print("finished", flush=True)
sys.exit(1)
"""


def test_ctrl_c_stops_a_run_cleanly_and_resume_continues_it_exactly(runs, tmp_path):
    config = SMALL_RUN.format(controller="decentralized", seed=9)
    child = subprocess.Popen([sys.executable, "-c", INTERRUPTED, str(tmp_path / "run"), config],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "generation 0"
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=120)
    assert child.returncode == 0, (out, err)
    assert out.splitlines()[-1] == "interrupted", (out, err)
    with modbots.open_run(tmp_path / "run") as run:
        assert run.meta("outcome") == "interrupted"
        stopped_at = run.last_generation
    assert stopped_at < 40
    # Resumed to the fixture's 3 generations (if it got that far, it is extended to 40 and the
    # first 3 compared).
    if stopped_at < 3:
        modbots.resume(tmp_path / "run", generations=3)
        same_runs(tmp_path / "run", runs["decentralized"])
    else:
        modbots.resume(tmp_path / "run")
        with modbots.open_run(tmp_path / "run") as ours, modbots.open_run(
                runs["decentralized"]) as theirs:
            pandas.testing.assert_frame_equal(
                ours.individuals().query("generation <= 3").reset_index(drop=True),
                theirs.individuals())
