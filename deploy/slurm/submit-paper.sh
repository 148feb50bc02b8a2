#!/usr/bin/env bash
# Submits the paper's experiment: the four controllers × N seeds, one Slurm job each
# (deploy/slurm/modbots.sbatch), each in its own run directory under runs/.
#
#   deploy/slurm/submit-paper.sh [SEEDS] [sbatch options...]
#   deploy/slurm/submit-paper.sh 10 --account=ec00 --time=48:00:00
#
# SEEDS defaults to 10 (seeds 1..SEEDS). Run it again after jobs were stopped at their
# walltime: a run that already finished resumes as "already finished" and exits at once, an
# unfinished one continues where it stopped.
set -euo pipefail
seeds="${1:-10}"
shift || true
here="$(cd "$(dirname "$0")" && pwd)"
for controller in sine centralized decentralized copy; do
  for seed in $(seq 1 "${seeds}"); do
    sbatch --job-name="modbots-${controller}-${seed}" \
      --export="ALL,CONTROLLER=${controller},SEED=${seed}" "$@" "${here}/modbots.sbatch"
  done
done
