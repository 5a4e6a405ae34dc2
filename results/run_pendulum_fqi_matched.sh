#!/usr/bin/env bash
# Control: FQI on the true-simulator data at MVR+FQI's offline budget (2000 x 100 instead of the
# paper's 5000 x 500), on the artefacts of `results/run_pendulum_paper.sh <seed>`: separates the
# effect of the data source (learned model vs true simulator) from the offline budget.
# Usage: bash results/run_pendulum_fqi_matched.sh <seed> [threads]  Output: outputs/pendulum_fqi2000/seed_<seed>/
set -e
SEED=${1:-0}
THREADS=${2:-1}
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=pendulum_fqi2000 seed=$SEED num_threads=$THREADS \
  progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts 'eval.methods=[FQI]' \
  algo.fqi.steps=2000 algo.fqi.batch_size=100
