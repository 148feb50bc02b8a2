#!/usr/bin/env bash
# Regenerates ctrnn_golden.json and mutation_rates.json (next to this script)
# with neat-python 0.92, installed into a throwaway venv.  Works from any cwd.
#   PYTHON=python3.11 ./generate.sh     # choose the interpreter (must be < 3.12)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="${PYTHON:-python3}"

# Python >= 3.12 sums floats with compensated summation; neat 0.92's sum/mean
# aggregations would then not match (generate.py checks this too).
if ! "$python" -c 'import sys; sys.exit(sys.version_info >= (3, 12))'; then
    echo "generate.sh: $("$python" -V 2>&1) is >= 3.12, whose float sum() is compensated;" \
         "use Python <= 3.11 (set PYTHON=...)" >&2
    exit 1
fi

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

"$python" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install --quiet --disable-pip-version-check neat-python==0.92

start=$(date +%s)
# PYTHONHASHSEED only for good measure: the generator's randomness is seeded
# and nothing it does depends on str hashing.
PYTHONHASHSEED=0 "$tmp/venv/bin/python" "$here/generate.py" --out-dir "$here"
echo "generate.sh: done in $(( $(date +%s) - start )) s"
