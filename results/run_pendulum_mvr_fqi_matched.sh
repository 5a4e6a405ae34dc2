#!/usr/bin/env bash
# Control: MVR+FQI (learned-model data, 60 queries) at FQI's offline budget (5000 x 500 instead of the
# appendix's 2000 x 100), on the artefacts of `results/run_pendulum_paper.sh <seed>`: with
# run_pendulum_fqi_matched.sh it separates the data source from the offline budget.
# Usage: bash results/run_pendulum_mvr_fqi_matched.sh <seed> [threads]  Output: outputs/pendulum_mvrfqi5000/seed_<seed>/
set -e
SEED=${1:-0}
THREADS=${2:-1}
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=pendulum_mvrfqi5000 seed=$SEED num_threads=$THREADS \
  progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts 'eval.methods=[MVR+FQI]' \
  algo.mvr_fqi.steps=5000 algo.mvr_fqi.batch_size=500
