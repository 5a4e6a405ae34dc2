#!/usr/bin/env bash
# The TV adversary's floor m: the main runs use the batch minimum of the backups (tv_floor=batch,
# the default); this reruns one robust method with m = 0 (tv_floor=zero, the released RFQI's value
# range [0, 1/(1 - gamma)]) on the artefacts of `results/run_pendulum_paper.sh <seed>`.
# Usage: bash results/run_pendulum_tvfloor.sh <seed> rfqi|mvr_rfqi [threads]
#   Output: outputs/pendulum_floor0_<method>/seed_<seed>/
set -e
SEED=${1:-0}
METHOD=${2:-rfqi}
THREADS=${3:-1}
export OMP_NUM_THREADS=$THREADS
if [ "$METHOD" = rfqi ]; then LABEL=RFQI; else LABEL=MVR+RFQI; fi
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=pendulum_floor0_$METHOD seed=$SEED \
  num_threads=$THREADS progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts \
  "eval.methods=[$LABEL]" +algo.loss_kwargs.tv_floor=zero
