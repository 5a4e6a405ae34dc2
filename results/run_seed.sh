#!/usr/bin/env bash
# Shared by results/run_<env>_3seeds.sh and run_cartpole_paper.sh: one seed of an experiment with extra overrides.
# Usage: bash results/run_seed.sh <experiment> <run name> <seed> <threads> [overrides...]
#   Output: outputs/<run name>/seed_<seed>/
set -e
EXPERIMENT=$1; NAME=$2; SEED=$3; THREADS=$4
shift 4
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=$EXPERIMENT name=$NAME seed=$SEED num_threads=$THREADS \
  progress=false "$@"
