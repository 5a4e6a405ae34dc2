#!/usr/bin/env bash
# 10 vs 100 candidate actions in the offline methods' BCQ evaluation policy (the released RFQI
# select_action decodes 100), Pendulum length perturbation, on the trained artefacts of
# `results/run_pendulum_paper.sh <seed>`: only the evaluation is recomputed.
# Usage: bash results/run_pendulum_policy_samples.sh <seed> [threads]  Output: outputs/pendulum_ps100/seed_<seed>/
exec bash "$(dirname "$0")/pendulum_seed_ablation.sh" "${1:-0}" "${2:-1}" pendulum_ps100 MVR+RFQI,MVR+FQI,RFQI,FQI \
  eval.policy_samples=100
