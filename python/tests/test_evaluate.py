"""Evaluations from Python equal `modbots-worker eval`'s and the golden record, on any number of
threads; traces equal `eval --trace`; Ctrl-C stops an evaluation cleanly."""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

import modbots
from conftest import CONTROLLERS, REPO, json_lines, worker

# `modbots-worker eval` prints these; the package's Evaluation has the same (without wall_ms).
FIELDS = ["status", "fitness", "expressed", "expressed_modules", "genome_modules",
          "early_stopped", "stop_time", "sim_steps"]


def as_cli(e: modbots.Evaluation) -> dict:
    d = e.to_dict()
    return {k: d[k] for k in FIELDS} | ({"error": d["error"]} if "error" in d else {})


def cli_records(genomes, tmp_path, *flags) -> list[dict]:
    path = tmp_path / "genomes.jsonl"
    modbots.write_genomes(path, genomes)
    records = json_lines(worker("eval", str(path), *flags).stdout)
    for r in records:
        r.pop("wall_ms")
    return records


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_results_are_modbots_worker_eval_s_bit_for_bit(controller, tmp_path):
    genomes = [modbots.Genome.random(controller, seed=21, index=k) for k in range(6)]
    ours = modbots.evaluate(genomes, threads=2)
    assert [as_cli(e) for e in ours] == cli_records(genomes, tmp_path)
    # Other settings, through the same names as the flags.
    settings = modbots.Settings("original-timing", early_stop=False, controller_steps=40)
    ours = modbots.evaluate(genomes, settings, threads=1)
    assert [as_cli(e) for e in ours] == cli_records(
        genomes, tmp_path, "--eval-preset", "original-timing", "--early-stop", "false",
        "--controller-steps", "40")
    assert all(math.isclose(e.stop_time, 9.8) for e in ours)
    # A failing health guard is a result too, with its reason.
    failing = modbots.Settings(max_body_speed=1.0)
    ours = modbots.evaluate(genomes[:2], failing)
    assert [e.status for e in ours] == ["failed", "failed"]
    assert [as_cli(e) for e in ours] == cli_records(genomes[:2], tmp_path, "--max-body-speed", "1")


def test_results_do_not_depend_on_the_number_of_threads():
    genomes = [modbots.Genome.random(c, seed=8, index=k) for c in CONTROLLERS for k in range(3)]
    one = modbots.evaluate(genomes, threads=1)
    assert modbots.evaluate(genomes, threads=3) == one
    assert modbots.evaluate(iter(genomes), threads=2) == one
    assert modbots.evaluate([]) == []


def fnv(text: str) -> str:
    h = 0xCBF29CE484222325
    for b in text.encode():
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def test_the_golden_evaluations_hold_in_the_wheel():
    golden = json.loads((REPO / "worker/tests/golden/evaluations.json").read_text())
    assert golden["model_version"] == modbots.MODEL_VERSION
    settings = {"paper": modbots.Settings(), "original-timing": modbots.Settings("original-timing"),
                "paper, max_body_speed 1": modbots.Settings(max_body_speed=1.0)}
    genomes = {(c, name): g for c in CONTROLLERS for name, g in modbots._modbots._golden_genomes(c)}
    checked = 0
    for case in golden["cases"]:
        g = genomes[(case["controller"], case["genome"])]
        assert fnv(g.to_json()) == case["genome_hash"]
        [e] = modbots.evaluate([g], settings[case["settings"]])
        bits = None if e.fitness is None else f"{_bits(e.fitness)}"
        assert (e.status, e.error, bits, e.expressed, e.early_stopped, _bits(e.stop_time),
                e.genome_modules) == (
            case["status"], case["reason"], case["fitness_bits"], case["expressed"],
            case["early_stopped"], case["stop_time_bits"], case["genome_modules"]), case
        checked += 1
    assert checked == len(golden["cases"]) >= 50


def _bits(x: float) -> str:
    import struct
    return struct.pack(">d", x).hex()


def test_the_trace_is_eval_trace_s(tmp_path):
    g = modbots.Genome.random("decentralized", seed=3, index=1)
    path = tmp_path / "g.json"
    path.write_text(g.to_json())
    csv_path = tmp_path / "trace.csv"
    [record] = json_lines(
        worker("eval", str(path), "--trace", str(csv_path), "--early-stop", "false").stdout)
    evaluation, frame = modbots.trace(g, modbots.Settings(early_stop=False))
    assert evaluation.fitness == record["fitness"]
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(frame.columns) == list(rows[0])
    # One row per expressed module per control step: the settle's 10 and the 100 calls.
    assert len(frame) == len(rows) == (10 + 100) * evaluation.expressed_modules
    for name in frame.columns:
        expected = [float(r[name]) for r in rows]
        assert [float(v) for v in frame[name]] == expected, name
    assert str(frame["step"].dtype) == "int64" and str(frame["t"].dtype) == "float64"
    # Without pandas: the same columns as NumPy arrays.
    _, arrays = modbots.trace(g, modbots.Settings(early_stop=False), pandas=False)
    assert list(arrays) == list(frame.columns)
    assert (arrays["joint_angle"] == frame["joint_angle"].to_numpy()).all()


def test_gltf_and_svg_are_written(tmp_path):
    g = modbots.Genome.random("sine", seed=1, index=3)
    e = modbots.write_gltf(g, tmp_path / "g.glb")
    assert e == modbots.evaluate([g])[0]
    data = (tmp_path / "g.glb").read_bytes()
    assert data[:4] == b"glTF" and int.from_bytes(data[8:12], "little") == len(data)
    modbots.write_svg(g, tmp_path / "g.svg", title="a <title> & more")
    svg = (tmp_path / "g.svg").read_text()
    assert svg.startswith("<svg") or svg.startswith("<?xml")
    assert "a &lt;title&gt; &amp; more" in svg


def test_bad_arguments_are_refused():
    g = modbots.Genome.random("sine", seed=1)
    with pytest.raises(ValueError, match="threads"):
        modbots.evaluate([g], threads=0)
    with pytest.raises(ValueError, match=r"genomes\[1\]"):
        modbots.evaluate([g, 3])
    with pytest.raises(TypeError):
        modbots.evaluate([g], settings="paper")


INTERRUPTED = """
import signal, sys, time, modbots
# Python leaves SIGINT ignored if it started so (a background job of a script, as CI may be):
# the handler an interactive Python has.
signal.signal(signal.SIGINT, signal.default_int_handler)
genomes = [modbots.Genome.random("centralized", seed=1, index=k) for k in range(400)]
settings = modbots.Settings(early_stop=False)
print("started", flush=True)
started = time.monotonic()
try:
    modbots.evaluate(genomes, settings, threads=2)
except KeyboardInterrupt:
    print(f"interrupted after {time.monotonic() - started:.2f} s", flush=True)
    sys.exit(0)
print("not interrupted", flush=True)
sys.exit(1)
"""


def test_ctrl_c_stops_an_evaluation_and_raises_keyboard_interrupt():
    child = subprocess.Popen([sys.executable, "-c", INTERRUPTED], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "started"
    time.sleep(1.5)
    sent = time.monotonic()
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    waited = time.monotonic() - sent
    assert child.returncode == 0, (out, err)
    assert out.startswith("interrupted after"), (out, err)
    # 400 full episodes take minutes; stopping waits only for the episodes in flight.
    assert waited < 30, waited
