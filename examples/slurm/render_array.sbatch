#!/bin/bash
# Render a large dataset as a Slurm array: one shard per task, all into one shared folder.
#   sbatch examples/slurm/render_array.sbatch
# then, once every task has finished:
#   sbatch --dependency=afterok:<array job id> --wrap ".venv/bin/scenegen merge /shared/data/big"
#SBATCH --job-name=scenegen-render
#SBATCH --array=0-15
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=02:00:00
#SBATCH --output=logs/render-%A_%a.out
set -euo pipefail
# --shard auto reads SLURM_ARRAY_TASK_ID / _MIN / _STEP / _COUNT: task i renders scenes with index = i mod 16
.venv/bin/scenegen render --scenes 1000 --frames 100 --out /shared/data/big --seed 0 \
    --workers "$SLURM_CPUS_PER_TASK" --shard auto --no-progress
