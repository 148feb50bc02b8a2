#!/usr/bin/env bash
# Submits the paper's experiment: the four controllers × N seeds (seeds 1..N, default 10).
#
# To a running experiment service (`modbots serve`), when MODBOTS_SERVER is set: 4 × N
# experiments submitted with `modbots submit`, whose workers come from
# deploy/slurm/workers.sbatch arrays. Each spec's request id is a hash of the spec, so running
# the script again submits nothing twice.
#
#   MODBOTS_SERVER=login-1:50051 MODBOTS_TOKEN=$(cat ~/.modbots-token) deploy/slurm/submit-paper.sh 10
#
# The paper's campaign (4 × 64 seeds) on a service run as a Slurm job (service.sbatch):
#
#   MODBOTS_SERVER=$(cat $MODBOTS_DATA/service.address) deploy/slurm/submit-paper.sh 64
#
# POPULATION and GENERATIONS, if set, override the paper's 50 and 500 (both ways).
#
# Otherwise as Slurm jobs, one per run (deploy/slurm/modbots.sbatch), each in its own run
# directory under runs/; extra arguments go to sbatch. Running it again after jobs were stopped
# at their walltime resumes the unfinished runs; finished ones exit at once.
#
#   deploy/slurm/submit-paper.sh 10 --account=ec00 --time=48:00:00
set -euo pipefail
seeds="${1:-10}"
shift || true
here="$(cd "$(dirname "$0")" && pwd)"
bin="${MODBOTS_BIN:+${MODBOTS_BIN%/}/}"
if [ -n "${MODBOTS_SERVER:-}" ]; then
  specs="$(mktemp -d)"
  trap 'rm -rf "${specs}"' EXIT
  for controller in sine centralized decentralized copy; do
    for seed in $(seq 1 "${seeds}"); do
      spec="${specs}/${controller}-seed${seed}.toml"
      printf 'controller = "%s"\nseed = %s\n' "${controller}" "${seed}" > "${spec}"
      [ -n "${POPULATION:-}" ] && printf 'population = %s\n' "${POPULATION}" >> "${spec}"
      [ -n "${GENERATIONS:-}" ] && printf 'generations = %s\n' "${GENERATIONS}" >> "${spec}"
      id="$("${bin}modbots" submit "${spec}" --name "paper ${controller} seed ${seed}")"
      echo "${controller} seed ${seed}: ${id}"
    done
  done
  exit 0
fi
for controller in sine centralized decentralized copy; do
  for seed in $(seq 1 "${seeds}"); do
    sbatch --job-name="modbots-${controller}-${seed}" \
      --export="ALL,CONTROLLER=${controller},SEED=${seed}" "$@" "${here}/modbots.sbatch"
  done
done
