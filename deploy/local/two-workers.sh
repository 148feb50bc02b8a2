#!/usr/bin/env bash
# A two-worker local cluster: starts two `modbots-worker serve` processes on loopback ports,
# runs `modbots run --workers ...` against them with the arguments given, and stops the
# workers when the run ends (or fails, or is interrupted).
#
#   deploy/local/two-workers.sh --controller copy --seed 3 --out runs/copy-3
#
# Binaries come from $MODBOTS_BIN (default: target/release, built with
# `cargo build --release --workspace`). Ports: $MODBOTS_PORTS (default "50061 50062").
# Threads per worker: $MODBOTS_WORKER_THREADS (default 1).
set -euo pipefail

bin="${MODBOTS_BIN:-target/release}"
ports="${MODBOTS_PORTS:-50061 50062}"
threads="${MODBOTS_WORKER_THREADS:-1}"
for b in modbots modbots-worker; do
  if [ ! -x "$bin/$b" ]; then
    echo "two-workers.sh: $bin/$b not found; run 'cargo build --release --workspace' or set MODBOTS_BIN" >&2
    exit 2
  fi
done

pids=()
cleanup() {
  for pid in "${pids[@]}"; do
    kill -TERM "$pid" 2>/dev/null || true
  done
  wait "${pids[@]}" 2>/dev/null || true
}
trap cleanup EXIT INT TERM

workers=()
for port in $ports; do
  "$bin/modbots-worker" serve --listen "127.0.0.1:$port" --threads "$threads" >/dev/null &
  pids+=($!)
  workers+=("127.0.0.1:$port")
done

# Wait until every worker accepts connections (at most 10 s).
for w in "${workers[@]}"; do
  port="${w##*:}"
  for _ in $(seq 100); do
    if (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then break; fi
    sleep 0.1
  done
done

list=$(IFS=,; echo "${workers[*]}")
"$bin/modbots" run --workers "$list" "$@"
