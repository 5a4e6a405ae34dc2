#!/usr/bin/env bash
# Control: FQI on the true-simulator data at MVR+FQI's offline budget (2000 x 100 instead of the
# paper's 5000 x 500), on the artefacts of `results/run_pendulum_paper.sh <seed>`: separates the
# effect of the data source (learned model vs true simulator) from the offline budget.
# Usage: bash results/run_pendulum_fqi_matched.sh <seed> [threads]  Output: outputs/pendulum_fqi2000/seed_<seed>/
exec bash "$(dirname "$0")/pendulum_seed_ablation.sh" "${1:-0}" "${2:-1}" pendulum_fqi2000 FQI \
  algo.fqi.steps=2000 algo.fqi.batch_size=100
