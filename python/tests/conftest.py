"""Shared fixtures: the workspace's binaries (MODBOTS_BIN_DIR, default target/debug) and small
stored runs made by `modbots run`, to compare the package with the command line."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
BIN = pathlib.Path(os.environ.get("MODBOTS_BIN_DIR", REPO / "target" / "debug"))
CONTROLLERS = ["sine", "centralized", "decentralized", "copy"]


def binary(name: str) -> str:
    path = BIN / name
    if not os.access(path, os.X_OK):
        raise RuntimeError(f"{path} is not built (cargo build --workspace, or set MODBOTS_BIN_DIR)")
    return str(path)


def run_cli(name: str, *args: str, input: str | None = None, check: bool = True):
    """Runs a workspace binary; returns the completed process (text)."""
    done = subprocess.run(
        [binary(name), *args], input=input, capture_output=True, text=True, timeout=600
    )
    if check and done.returncode != 0:
        raise AssertionError(f"{name} {' '.join(args)} exited {done.returncode}:\n{done.stderr}")
    return done


def modbots(*args: str, **kw):
    return run_cli("modbots", *args, **kw)


def worker(*args: str, **kw):
    return run_cli("modbots-worker", *args, **kw)


def json_lines(text: str) -> list:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


# A short episode and a small population, so that a run of a few generations takes seconds.
SMALL_RUN = """
controller = "{controller}"
seed = {seed}
population = 6
generations = 3

[eval]
controller_steps = 15
"""


@pytest.fixture(scope="session")
def runs(tmp_path_factory) -> dict[str, pathlib.Path]:
    """One finished small run per controller, made by `modbots run --threads 2`."""
    made = {}
    for k, controller in enumerate(CONTROLLERS):
        root = tmp_path_factory.mktemp(f"run-{controller}")
        config = root / "experiment.toml"
        config.write_text(SMALL_RUN.format(controller=controller, seed=7 + k))
        out = root / "run"
        modbots("run", "--config", str(config), "--threads", "2", "--out", str(out))
        made[controller] = out
    return made
