#!/usr/bin/env bash
# The TV adversary's floor m: the main runs use the batch minimum of the backups (tv_floor=batch,
# the default); this reruns one robust method with m = 0 (tv_floor=zero, the released RFQI's value
# range [0, 1/(1 - gamma)]) on the artefacts of `results/run_pendulum_paper.sh <seed>`.
# Usage: bash results/run_pendulum_tvfloor.sh <seed> rfqi|mvr_rfqi [threads]
#   Output: outputs/pendulum_floor0_<method>/seed_<seed>/
METHOD=${2:-rfqi}
if [ "$METHOD" = rfqi ]; then LABEL=RFQI; else LABEL=MVR+RFQI; fi
exec bash "$(dirname "$0")/pendulum_seed_ablation.sh" "${1:-0}" "${3:-1}" pendulum_floor0_$METHOD $LABEL \
  +algo.loss_kwargs.tv_floor=zero
