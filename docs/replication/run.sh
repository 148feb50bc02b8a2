#!/usr/bin/env bash
# The reduced replication committed in this directory: the paper's four controllers x 10 seeds
# x 100 generations at the paper's presets (population 50, tournament 4, no elitism), each run on
# the default two local worker processes, then one report over all 40 runs.
#
#   docs/replication/run.sh [RUNS_DIR]     (default: runs/replication)
#
# Runs already finished in RUNS_DIR are kept; an interrupted one is resumed. Seeds go round the
# controllers so a partial replication stays balanced. Wall times go to RUNS_DIR/times.tsv.
set -euo pipefail
cd "$(dirname "$0")/../.."
runs="${1:-runs/replication}"
bin="${MODBOTS_BIN:-target/release/modbots}"
mkdir -p "$runs"
[ -f "$runs/times.tsv" ] || printf 'controller\tseed\tseconds\n' > "$runs/times.tsv"
start_all=$(date +%s)
for seed in $(seq 1 10); do
  for controller in sine centralized decentralized copy; do
    dir="$runs/$controller-seed$seed"
    if grep -q "^$controller	$seed	" "$runs/times.tsv"; then
      continue
    fi
    start=$(date +%s)
    if [ -e "$dir/run.sqlite" ]; then
      "$bin" resume "$dir"
    else
      "$bin" run --controller "$controller" --seed "$seed" --generations 100 --out "$dir"
    fi
    printf '%s\t%s\t%s\n' "$controller" "$seed" "$(( $(date +%s) - start ))" >> "$runs/times.tsv"
  done
done
echo "all runs: $(( $(date +%s) - start_all )) s" >&2
"$bin" report "$runs"/*-seed* --out docs/replication/report
