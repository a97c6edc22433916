#!/usr/bin/env bash
# Worker daemons on a GPU cluster: one array task per GPU, each a `bouncemap work`
# against a coordinator running elsewhere. Slurm sends SIGTERM 120 s before the time
# limit (--signal), and the worker checkpoints its collision and hands the job back;
# the next array task (or any worker) resumes it from the checkpoint.
#
#   export BOUNCEMAP_SERVER=http://coordinator.example.org:8470   # serve with --public-name coordinator.example.org
#   export BOUNCEMAP_WORKER_TOKEN=...          # the coordinator's --worker-token
#   sbatch --array=0-15 deploy/slurm/bouncemap-workers.sbatch
#
#SBATCH --job-name=bouncemap-worker
#SBATCH --gres=gpu:1
#SBATCH --cpus-per-task=4
#SBATCH --mem=16G
#SBATCH --time=24:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --output=bouncemap-worker-%A_%a.log
#SBATCH --requeue
set -euo pipefail
: "${BOUNCEMAP_SERVER:?set BOUNCEMAP_SERVER to the coordinator URL}"
: "${BOUNCEMAP_WORKER_TOKEN:?set BOUNCEMAP_WORKER_TOKEN}"
BOUNCEMAP="${BOUNCEMAP:-bouncemap}"
# Results not yet acknowledged survive in the outbox: keep it on shared or local
# persistent storage, one per array index, so a requeued task sends them first.
WORK_DIR="${BOUNCEMAP_WORK_DIR:-$HOME/.bouncemap/worker-${SLURM_ARRAY_TASK_ID:-0}}"
mkdir -p "$WORK_DIR"
# exec: the worker itself receives Slurm's SIGTERM. One GPU runner on the task's GPU
# (Slurm exposes only the allocated device).
exec "$BOUNCEMAP" work --gpus all \
    --server "$BOUNCEMAP_SERVER" \
    --name "slurm-${SLURM_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID:-0}" \
    --threads "${SLURM_CPUS_PER_TASK:-4}" \
    --work-dir "$WORK_DIR" \
    --checkpoint-every-s 600
