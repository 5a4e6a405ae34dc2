#!/usr/bin/env bash
# Control for results/run_pendulum_divergences.sh: MVR+RFQI with the main runs' single-sample TV
# target (dual network) at the K-sample runs' budget (2000 x 100, rho 0.3), same artefacts.
# Usage: bash results/run_pendulum_tv2000.sh <seed> [threads]  Output: outputs/pendulum_tv2000/seed_<seed>/
set -e
SEED=${1:-0}
THREADS=${2:-1}
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=pendulum_tv2000 seed=$SEED num_threads=$THREADS \
  progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts 'eval.methods=[MVR+RFQI]' \
  algo.mvr_rfqi.steps=2000
