#!/usr/bin/env bash
# Radius sweep on the artefacts of `results/run_pendulum_paper.sh <seed>` (same datasets; only the
# offline stage and the evaluation are new): RFQI (true-simulator data, 2000 x 100) at
# rho = 0.1, 0.3, 0.5 (the paper's best, 0.9, is the main run) and MVR+RFQI (learned-model data,
# 5000 x 100) at rho = 0.1, 0.9 (main run: 0.3). TV sets, single-sample dual as in the main runs.
# Usage: bash results/run_pendulum_rho.sh <seed> rfqi|mvr_rfqi [threads]
#   Output: outputs/pendulum_rho_<method>/<override dir>/ (sequential hydra multirun).
set -e
SEED=${1:-0}
METHOD=${2:-rfqi}
THREADS=${3:-1}
export OMP_NUM_THREADS=$THREADS
if [ "$METHOD" = rfqi ]; then LABEL=RFQI; RHOS=0.1,0.3,0.5; else LABEL=MVR+RFQI; RHOS=0.1,0.9; fi
exec .venv/bin/python -m torchrl_dr.run -m experiment=pendulum name=pendulum_rho_$METHOD seed=$SEED \
  num_threads=$THREADS progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts \
  "eval.methods=[$LABEL]" algo.$METHOD.rho=$RHOS
