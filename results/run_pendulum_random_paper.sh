#!/usr/bin/env bash
# MVR vs random queries at the same budget (60), Pendulum length perturbation, paper settings:
# the same command as `results/run_pendulum_paper.sh <seed>` with collector=random (queries drawn
# uniformly from S x A instead of at argmax sigma), MVR+RFQI only (its SAC behaviour policy, dataset
# and 5000 x 100 RFQI are retrained on the random-query model).
# Usage: bash results/run_pendulum_random_paper.sh <seed> [threads]  Output: outputs/pendulum_random_paper/seed_<seed>/
set -e
SEED=${1:-0}
THREADS=${2:-1}
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=pendulum_random_paper seed=$SEED \
  num_threads=$THREADS progress=false collector=random collector.budget=60 'eval.methods=[MVR+RFQI]'
