"""Genomes from Python equal the command line's: random, JSON, mutation, validation, exports."""

from __future__ import annotations

import json
import pickle

import pytest

import modbots
from conftest import CONTROLLERS, json_lines, modbots as cli


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_random_genomes_are_the_command_line_s(controller):
    printed = cli("genome", "random", "--controller", controller, "--seed", "3", "--count", "8")
    lines = printed.stdout.splitlines()
    ours = [modbots.Genome.random(controller, seed=3, index=k).to_json() for k in range(8)]
    assert ours == lines
    assert len(set(ours)) == 8


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_mutations_and_their_logs_are_genome_mutate_s(controller, tmp_path):
    genomes = [modbots.Genome.random(controller, seed=5, index=k) for k in range(6)]
    path = tmp_path / "parents.jsonl"
    modbots.write_genomes(path, genomes)
    printed = cli("genome", "mutate", str(path), "--seed", "11", "--log")
    logs = json_lines(printed.stderr)
    for k, (genome, line) in enumerate(zip(genomes, printed.stdout.splitlines(), strict=True)):
        child, log = genome.mutate(11, individual=k)
        assert child.to_json() == line
        assert log == logs[k]
    # Given rates, as the flags give them.
    printed = cli("genome", "mutate", str(path), "--seed", "2", "--body-rate", "0.5",
                  "--control-rate", "0.9", "--sigma", "0.1")
    for k, (genome, line) in enumerate(zip(genomes, printed.stdout.splitlines(), strict=True)):
        child, _ = genome.mutate(2, individual=k, body_rate=0.5, control_rate=0.9, sigma=0.1)
        assert child.to_json() == line
    # Other generations are other streams.
    assert genomes[0].mutate(11, generation=1)[0] != genomes[0].mutate(11)[0]


def test_bad_rates_are_refused_by_name():
    g = modbots.Genome.random("sine", seed=1)
    with pytest.raises(ValueError, match="sigma"):
        g.mutate(1, sigma=-1.0)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_json_round_trips_exactly_and_pickles(controller, tmp_path):
    g = modbots.Genome.random(controller, seed=9, index=2)
    assert modbots.Genome.from_json(g.to_json()) == g
    assert pickle.loads(pickle.dumps(g)) == g
    path = tmp_path / "g.jsonl"
    modbots.write_genomes(path, [g, g])
    assert modbots.read_genomes(path) == [g, g]
    summary = cli("genome", "validate", str(path)).stdout.splitlines()[0]
    assert summary == (f"genome 1: ok: {g.module_count} modules, depth {g.depth}, "
                       f"controller {controller}, {g.parameter_count} parameters")


def test_the_body_tree_is_the_json_s():
    for k in range(20):
        g = modbots.Genome.random("copy", seed=4, index=k)
        doc = json.loads(g.to_json())["body"]["modules"]
        modules = g.modules()
        assert len(modules) == g.module_count == len(doc)
        assert g.body.index == 0 and g.body.parent is None and g.body.depth == 0
        for m, gene in zip(modules, doc, strict=True):
            assert m.angle == gene["angle"]
            kids = [None if c is None else c.index for c in m.children]
            assert kids == gene["children"]
            for slot, c in zip(["top", "+x", "-x"], m.children):
                if c is not None:
                    assert (c.parent, c.slot, c.depth) == (m.index, slot, m.depth + 1)
        assert max(m.depth for m in modules) + 1 == g.depth


def test_a_bad_genome_raises_genome_error_with_every_path(tmp_path):
    doc = json.loads(modbots.Genome.random("sine", seed=1).to_json())
    doc["body"]["modules"][0]["angle"] = 45
    doc["body"]["modules"][0]["sine"]["amplitude"] = 7.0
    text = json.dumps(doc)
    with pytest.raises(modbots.GenomeError) as raised:
        modbots.Genome.from_json(text)
    err = raised.value
    assert isinstance(err, ValueError)
    assert err.genome is None
    paths = [p for p, _ in err.errors]
    assert paths and paths[0] == "body.modules[0].angle", err.errors
    # The command line names the same problems.
    path = tmp_path / "bad.json"
    path.write_text(text)
    refused = cli("genome", "validate", str(path), check=False)
    assert refused.returncode == 2
    assert refused.stderr.strip() == str(err)

    # Validation (after decoding) reports every problem it finds.
    doc = json.loads(modbots.Genome.random("sine", seed=1).to_json())
    doc["body"]["modules"][0]["sine"]["amplitude"] = 7.0
    doc["body"]["modules"][0]["children"] = [5, None, None]
    with pytest.raises(modbots.GenomeError) as raised:
        modbots.Genome.from_json(json.dumps(doc))
    assert len(raised.value.errors) >= 2, raised.value.errors
    assert all(p.startswith("body.modules[0]") for p, _ in raised.value.errors), raised.value.errors

    # In a file of several, the genome is numbered from 1.
    good = modbots.Genome.random("sine", seed=1).to_json()
    path = tmp_path / "some.jsonl"
    path.write_text(good + "\n" + json.dumps(doc) + "\n")
    with pytest.raises(modbots.GenomeError) as raised:
        modbots.read_genomes(path)
    assert raised.value.genome == 2
    assert str(raised.value).startswith("genome 2: body.modules[0]")


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="sinus"):
        modbots.Genome.random("sinus", seed=1)
    with pytest.raises(ValueError, match="genomes\\[1\\]"):
        modbots.write_genomes("/dev/null", [modbots.Genome.random("sine", 1), "not a genome"])
    with pytest.raises(FileNotFoundError):
        modbots.read_genomes("/nonexistent/genomes.jsonl")


@pytest.mark.parametrize("controller", ["sine", "centralized"])
def test_exports_are_genome_export_s(controller, tmp_path):
    g = modbots.Genome.random(controller, seed=2, index=1)
    path = tmp_path / "g.json"
    path.write_text(g.to_json())
    cli("genome", "export", str(path), "--mjcf", str(tmp_path / "g.xml"),
        "--urdf", str(tmp_path / "g.urdf"), "--physics-step", "0.01")
    settings = modbots.Settings(physics_step=0.01)
    assert g.to_mjcf(settings) == (tmp_path / "g.xml").read_text()
    assert g.to_urdf(settings) == (tmp_path / "g.urdf").read_text()
    assert g.to_mjcf() != g.to_mjcf(settings)


def test_settings_take_the_command_line_s_names_and_checks():
    s = modbots.Settings(early_stop=False, controller_steps=50)
    assert (s.early_stop, s.controller_steps, s.physics_step) == (False, 50, 0.02)
    assert modbots.Settings.from_toml(s.to_toml()) == s
    assert modbots.Settings("original-timing").to_dict()["end_at_last_call"] is True
    assert s.replace(controller_steps=100) == modbots.Settings(early_stop=False)
    for bad, name in [({"controler_steps": 3}, "controler_steps"),
                      ({"controller_steps": 2.5}, "controller_steps"),
                      ({"physics_step": 0.0}, "physics_step"),
                      ({"ctrnn_update": "fast"}, "ctrnn_update")]:
        with pytest.raises(ValueError, match=name):
            modbots.Settings(**bad)
    with pytest.raises(ValueError, match="preset"):
        modbots.Settings("quick")
    with pytest.raises(TypeError, match="early_stop"):
        modbots.Settings(early_stop=[True])
    with pytest.raises(AttributeError):
        s.no_such_field
