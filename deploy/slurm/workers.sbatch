#!/usr/bin/env bash
# Workers for a running experiment service (the elastic case): every task of this job array
# starts a modbots worker that joins the master at MODBOTS_MASTER, takes jobs from all its
# experiments, and leaves when the task ends (walltime, scancel). The master drops a worker that
# stops heartbeating and requeues its jobs, so workers may come and go at any time without
# changing any result.
#
#   modbots serve --listen 0.0.0.0:50051 --local-workers 0 &      # on a login or service node
#   sbatch --array=0-7 --export=ALL,MODBOTS_MASTER=login-1:50051 deploy/slurm/workers.sbatch
#
# Settings (environment, e.g. through --export):
#   MODBOTS_MASTER  host:port of `modbots serve` (this or MODBOTS_MASTER_FILE is required)
#   MODBOTS_MASTER_FILE  a file holding host:port, as deploy/slurm/service.sbatch writes it: the
#                   worker joins whatever address it holds, and when it changes (the service
#                   was restarted on another node) the worker is restarted to join the new one
#   MODBOTS_FOLLOW_SECONDS  how often that file is read (default 10)
#   MODBOTS_TOKEN   the service's token (required off loopback; the master's --token-file content)
#   MODBOTS_BIN     where the modbots-worker binary is (default: on PATH)
#   MODBOTS_PORT    the worker's port (default 0: any free port, advertised to the master)
#
# Threads per worker = --cpus-per-task. The worker tells the master its node's hostname and
# port; the master must be able to reach the compute nodes there.
#
#SBATCH --job-name=modbots-workers
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=16
#SBATCH --mem-per-cpu=1G
#SBATCH --time=24:00:00
#SBATCH --output=modbots-workers-%A_%a.out
##SBATCH --account=ec00        # Fox: your project account
set -euo pipefail

if [ -z "${MODBOTS_MASTER:-}" ] && [ -z "${MODBOTS_MASTER_FILE:-}" ]; then
  echo "workers.sbatch: set MODBOTS_MASTER to the host:port of \`modbots serve\` (or MODBOTS_MASTER_FILE to a file holding it)" >&2
  exit 2
fi
BIN="${MODBOTS_BIN:+${MODBOTS_BIN%/}/}"
if ! command -v "${BIN}modbots-worker" >/dev/null; then
  echo "workers.sbatch: ${BIN}modbots-worker not found; build with \`cargo build --release\` and set MODBOTS_BIN" >&2
  exit 2
fi
THREADS="${SLURM_CPUS_PER_TASK:-1}"
PORT="${MODBOTS_PORT:-0}"
worker=("${BIN}modbots-worker" serve --listen "0.0.0.0:${PORT}" --threads "${THREADS}")

if [ -z "${MODBOTS_MASTER_FILE:-}" ]; then
  # exec: Slurm's TERM at the end of the task goes straight to the worker, which stops cleanly.
  exec "${worker[@]}" --master "${MODBOTS_MASTER}"
fi

# Follow the address file: (re)start the worker whenever the address in it changes.
current=""
pid=""
trap 'if [ -n "${pid}" ]; then kill -TERM "${pid}" 2>/dev/null || true; wait "${pid}" 2>/dev/null || true; fi; exit 0' TERM INT
while true; do
  address="$(cat "${MODBOTS_MASTER_FILE}" 2>/dev/null || true)"
  if [ -n "${address}" ] && [ "${address}" != "${current}" ]; then
    if [ -n "${pid}" ]; then
      echo "workers.sbatch: the service moved to ${address}; restarting the worker"
      kill -TERM "${pid}" 2>/dev/null || true
      wait "${pid}" 2>/dev/null || true
    fi
    "${worker[@]}" --master "${address}" &
    pid=$!
    current="${address}"
  fi
  if [ -n "${pid}" ] && ! kill -0 "${pid}" 2>/dev/null; then
    # The worker ended by itself (refused by the master): so does the task.
    wait "${pid}" && exit 0 || exit $?
  fi
  sleep "${MODBOTS_FOLLOW_SECONDS:-10}" & wait $! || true
done
