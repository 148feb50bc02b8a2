#!/usr/bin/env bash
# One experiment as one Slurm job: a modbots worker on every allocated node (srun, one task per
# node, threads = --cpus-per-task) and the master (`modbots run`, or `modbots resume` when the
# run directory already holds the run) in the batch shell on the first node.
#
#   sbatch --export=ALL,CONTROLLER=copy,SEED=3 deploy/slurm/modbots.sbatch
#
# Before the walltime Slurm sends USR1 to this shell (--signal=B:USR1@600), which forwards it to
# the master: the master takes no new job, lets the episodes in flight end, closes the store and
# exits 3. Submitting the same command again resumes the run where it stopped, with results
# identical to an uninterrupted run.
#
# Settings (environment, e.g. through --export):
#   CONTROLLER   sine | centralized | decentralized | copy        (default sine)
#   SEED         the experiment's seed                              (default 1)
#   CONFIG       an experiment TOML instead of CONTROLLER/SEED defaults (optional)
#   GENERATIONS, POPULATION   overrides (optional)
#   RUN_DIR      the run directory, on storage every node sees (default
#                $SLURM_SUBMIT_DIR/runs/$CONTROLLER-seed$SEED)
#   MODBOTS_BIN  where the modbots and modbots-worker binaries are (default: on PATH)
#   MODBOTS_PORT the workers' port (default 50061)
#   MODBOTS_TOKEN the shared secret between master and workers (default: a fresh random one per
#                job, kept in this job's environment only)
#
# On Fox (University of Oslo), set your project account and, if you built modbots elsewhere,
# MODBOTS_BIN; nothing else is site-specific. See README.md, "Running on a Slurm cluster".
#
#SBATCH --job-name=modbots
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=16
#SBATCH --mem-per-cpu=1G
#SBATCH --time=24:00:00
#SBATCH --signal=B:USR1@600
#SBATCH --output=modbots-%j.out
##SBATCH --account=ec00        # Fox: your project account
set -euo pipefail

# Slurm may send the pre-walltime signal early (up to a minute before the time asked for),
# even before the master runs: remember it, and do not start a run that would be stopped at once.
stop_requested=0
trap 'stop_requested=1' USR1 TERM

CONTROLLER="${CONTROLLER:-sine}"
SEED="${SEED:-1}"
RUN_DIR="${RUN_DIR:-${SLURM_SUBMIT_DIR:-$PWD}/runs/${CONTROLLER}-seed${SEED}}"
PORT="${MODBOTS_PORT:-50061}"
BIN="${MODBOTS_BIN:+${MODBOTS_BIN%/}/}"
THREADS="${SLURM_CPUS_PER_TASK:-1}"

for exe in modbots modbots-worker; do
  if ! command -v "${BIN}${exe}" >/dev/null; then
    echo "modbots.sbatch: ${BIN}${exe} not found; build with \`cargo build --release\` and set MODBOTS_BIN" >&2
    exit 2
  fi
done

# Workers listen on the nodes' network, so they require a token; srun passes the environment on.
if [ -z "${MODBOTS_TOKEN:-}" ]; then
  MODBOTS_TOKEN="$(head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n')"
fi
export MODBOTS_TOKEN

# One worker per node. --overlap: the batch shell (and the master in it) holds CPUs of the first
# node, and job steps do not share CPUs by default, so without it the worker step could wait.
srun --overlap --nodes="${SLURM_JOB_NUM_NODES}" --ntasks-per-node=1 --cpus-per-task="${THREADS}" \
  "${BIN}modbots-worker" serve --listen "0.0.0.0:${PORT}" --threads "${THREADS}" &
workers=$!

# The workers' addresses come from the job's node list: no hostfile.
addresses="$(scontrol show hostnames "${SLURM_JOB_NODELIST}" | sed "s/\$/:${PORT}/" | paste -sd, -)"

# Wait until every worker accepts connections (a minute at most).
for address in ${addresses//,/ }; do
  host="${address%:*}"
  for attempt in $(seq 120); do
    if (exec 3<>"/dev/tcp/${host}/${PORT}") 2>/dev/null; then break; fi
    if ! kill -0 "${workers}" 2>/dev/null; then
      echo "modbots.sbatch: the worker step ended before ${address} listened" >&2
      exit 1
    fi
    [ "${attempt}" = 120 ] && { echo "modbots.sbatch: ${address} never listened" >&2; kill "${workers}"; exit 1; }
    sleep 0.5
  done
done

if [ -f "${RUN_DIR}/run.sqlite" ]; then
  echo "modbots.sbatch: resuming ${RUN_DIR}"
  command=("${BIN}modbots" resume "${RUN_DIR}")
  [ -n "${GENERATIONS:-}" ] && command+=(--generations "${GENERATIONS}")
else
  command=("${BIN}modbots" run --out "${RUN_DIR}")
  if [ -n "${CONFIG:-}" ]; then
    command+=(--config "${CONFIG}")
  else
    command+=(--controller "${CONTROLLER}" --seed "${SEED}")
  fi
  [ -n "${GENERATIONS:-}" ] && command+=(--generations "${GENERATIONS}")
  [ -n "${POPULATION:-}" ] && command+=(--population "${POPULATION}")
fi
command+=(--workers "${addresses}")

if [ "${stop_requested}" = 1 ]; then
  echo "modbots.sbatch: stop signal before the master started; submit the same command again to run ${RUN_DIR}"
  kill "${workers}" 2>/dev/null || true
  exit 3
fi
"${command[@]}" &
master=$!
# Slurm signals this shell (B:), which passes the signal to the master and keeps waiting.
trap 'echo "modbots.sbatch: stop signal: the master finishes its episodes in flight"; kill -USR1 "${master}" 2>/dev/null || true' USR1 TERM
status=0
while true; do
  wait "${master}" && status=0 || status=$?
  # A trapped signal interrupts `wait` (status > 128) while the master still runs.
  kill -0 "${master}" 2>/dev/null || break
done

kill "${workers}" 2>/dev/null || true
wait "${workers}" 2>/dev/null || true

case "${status}" in
  0) echo "modbots.sbatch: ${RUN_DIR} finished" ;;
  3) echo "modbots.sbatch: ${RUN_DIR} stopped before the walltime; submit the same command again to resume it" ;;
  *) echo "modbots.sbatch: the master failed (exit ${status}); see ${RUN_DIR}/run.log" >&2 ;;
esac
exit "${status}"
