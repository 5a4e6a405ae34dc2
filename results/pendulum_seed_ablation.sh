#!/usr/bin/env bash
# Shared by the results/run_pendulum_<ablation>.sh scripts: reruns some methods of
# `experiment=pendulum` with extra overrides on the artefacts of `results/run_pendulum_paper.sh <seed>`
# (every finished stage whose settings match is skipped by its content hash).
# Usage: bash results/pendulum_seed_ablation.sh <seed> <threads> <run name> <method labels> [overrides...]
#   Output: outputs/<run name>/seed_<seed>/
set -e
SEED=$1; THREADS=$2; NAME=$3; METHODS=$4
shift 4
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=$NAME seed=$SEED num_threads=$THREADS \
  progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts "eval.methods=[$METHODS]" "$@"
