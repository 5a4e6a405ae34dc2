#!/usr/bin/env bash
# 10 vs 100 candidate actions in the offline methods' BCQ evaluation policy (the released RFQI
# select_action decodes 100), Pendulum length perturbation, on the trained artefacts of
# `results/run_pendulum_paper.sh <seed>`: only the evaluation is recomputed.
# Usage: bash results/run_pendulum_policy_samples.sh <seed> [threads]  Output: outputs/pendulum_ps100/seed_<seed>/
set -e
SEED=${1:-0}
THREADS=${2:-1}
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=pendulum_ps100 seed=$SEED num_threads=$THREADS \
  progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts eval.policy_samples=100 \
  'eval.methods=[MVR+RFQI,MVR+FQI,RFQI,FQI]'
