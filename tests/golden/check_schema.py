"""Checks docs/genome.md's JSON Schema against real genomes: the documentation's examples and
the golden genome vectors must all conform (run by .ci/run with the `jsonschema` package)."""
import json
import re
import sys
from pathlib import Path

import jsonschema

root = Path(__file__).resolve().parents[2]
doc = (root / "docs" / "genome.md").read_text()
blocks = re.findall(r"<!-- (example: \w+|schema) -->\n```json\n(.*?)\n```", doc, re.S)
schema = json.loads(next(body for name, body in blocks if name == "schema"))
jsonschema.Draft202012Validator.check_schema(schema)
validator = jsonschema.Draft202012Validator(schema)

genomes = [(name, json.loads(body)) for name, body in blocks if name != "schema"]
for path in sorted((root / "common" / "tests" / "golden").glob("genomes-*.jsonl")):
    genomes += [(f"{path.name}:{i + 1}", json.loads(line)) for i, line in enumerate(path.read_text().splitlines())]
failed = 0
for name, genome in genomes:
    for error in validator.iter_errors(genome):
        failed += 1
        print(f"{name}: {'/'.join(map(str, error.path))}: {error.message}", file=sys.stderr)
if failed:
    sys.exit(f"{failed} schema violations")

# The schema must also be able to say no.
bad = json.loads(json.dumps(genomes[0][1]))
bad["body"]["modules"][0]["angle"] = 45
bad["body"]["modules"][0]["colour"] = "red"
if len(list(validator.iter_errors(bad))) != 2:
    sys.exit("the schema accepts a bad angle or an unknown field")
print(f"{len(genomes)} genomes conform to the schema in docs/genome.md")
