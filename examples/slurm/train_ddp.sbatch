#!/bin/bash
# Data-parallel training on 2 nodes x 8 GPUs: one torchrun per node, 8 ranks each (one per GPU).
#   sbatch examples/slurm/train_ddp.sbatch
#SBATCH --job-name=darnn-train
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=32
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --output=logs/train-%j.out
set -euo pipefail
head=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
# 16 ranks x batch 1 = an effective batch of 16: 2500 iterations see the clips of the paper's 40000.
# --resume: a requeued job continues from the last checkpoint (rank 0 writes it, every rank reads it).
srun .venv/bin/torchrun --nnodes "$SLURM_NNODES" --nproc-per-node 8 \
    --rdzv-backend c10d --rdzv-endpoint "$head:29500" --rdzv-id "$SLURM_JOB_ID" \
    .venv/bin/darnn-bench train --data /shared/data/shapenet_scene --out /shared/runs/darnn-rgbd \
    --model darnn --input rgbd --iterations 2500 --lr 1e-4 --checkpoint-every 250 \
    --backbone-weights hed --resume --no-progress
