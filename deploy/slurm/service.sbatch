#!/usr/bin/env bash
# The experiment service as a Slurm job: `modbots serve` on one node, for a campaign whose
# experiments are submitted to it (deploy/slurm/campaign.sh) and whose workers join it as a job
# array (deploy/slurm/workers.sbatch with MODBOTS_MASTER_FILE).
#
#   sbatch --export=ALL,MODBOTS_DATA=/cluster/projects/ec00/modbots deploy/slurm/service.sbatch
#
# The service writes its address (host:port) to $MODBOTS_DATA/service.address once it serves;
# workers started with MODBOTS_MASTER_FILE=$MODBOTS_DATA/service.address follow that file.
#
# When the allocation ends: Slurm sends USR1 to this shell before the walltime
# (--signal=B:USR1@120), which passes it to the service. The service takes no new job, lets the
# episodes in flight end, leaves every experiment's generation in progress uncommitted and
# exits. Submit the same command again: the new service (on whichever node Slurm gives it)
# resumes every queued or running experiment from its last committed generation, with results
# identical to an uninterrupted campaign, and rewrites service.address; the workers move to it.
#
# Settings (environment, e.g. through --export):
#   MODBOTS_DATA   the service's data directory, on storage every node sees (required)
#   MODBOTS_TOKEN  the secret every client and worker presents (required: the service listens
#                  on the node's network); e.g. export it from a file only you can read
#   MODBOTS_BIN    where the modbots binary is (default: on PATH)
#   MODBOTS_PORT   the port to listen on (default 50051)
#   MAX_RUNNING    at most this many experiments at once (default: no limit)
#
##SBATCH --account=ec00        # Fox: your project account
#SBATCH --job-name=modbots-service
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --mem=32G
#SBATCH --time=7-00:00:00
#SBATCH --signal=B:USR1@120
#SBATCH --output=modbots-service-%j.out
set -euo pipefail

stop_requested=0
trap 'stop_requested=1' USR1 TERM

if [ -z "${MODBOTS_DATA:-}" ]; then
  echo "service.sbatch: set MODBOTS_DATA to the service's data directory (shared storage)" >&2
  exit 2
fi
if [ -z "${MODBOTS_TOKEN:-}" ]; then
  echo "service.sbatch: set MODBOTS_TOKEN: the service listens on the node's network" >&2
  exit 2
fi
BIN="${MODBOTS_BIN:+${MODBOTS_BIN%/}/}"
if ! command -v "${BIN}modbots" >/dev/null; then
  echo "service.sbatch: ${BIN}modbots not found; build with \`cargo build --release\` and set MODBOTS_BIN" >&2
  exit 2
fi
PORT="${MODBOTS_PORT:-50051}"
mkdir -p "${MODBOTS_DATA}"
address_file="${MODBOTS_DATA}/service.address"

command=("${BIN}modbots" serve --listen "0.0.0.0:${PORT}" --local-workers 0 --data "${MODBOTS_DATA}")
[ -n "${MAX_RUNNING:-}" ] && command+=(--max-running "${MAX_RUNNING}")

if [ "${stop_requested}" = 1 ]; then
  echo "service.sbatch: stop signal before the service started; submit the same command again"
  exit 3
fi
"${command[@]}" &
service=$!
trap 'echo "service.sbatch: stop signal: the service finishes its episodes in flight"; kill -USR1 "${service}" 2>/dev/null || true' USR1 TERM

# Publish the address once the service accepts connections (a minute at most).
host="$(hostname)"
for attempt in $(seq 120); do
  if (exec 3<>"/dev/tcp/127.0.0.1/${PORT}") 2>/dev/null; then
    echo "${host}:${PORT}" > "${address_file}.tmp"
    mv "${address_file}.tmp" "${address_file}"
    echo "service.sbatch: serving on ${host}:${PORT}, data in ${MODBOTS_DATA}"
    break
  fi
  if ! kill -0 "${service}" 2>/dev/null; then
    break
  fi
  sleep 0.5
done

status=0
while true; do
  wait "${service}" && status=0 || status=$?
  # A trapped signal interrupts `wait` (status > 128) while the service still runs.
  kill -0 "${service}" 2>/dev/null || break
done
case "${status}" in
  0) echo "service.sbatch: the service stopped; submit the same command again to resume its experiments" ;;
  *) echo "service.sbatch: the service failed (exit ${status}); see ${MODBOTS_DATA}/serve.log" >&2 ;;
esac
exit "${status}"
