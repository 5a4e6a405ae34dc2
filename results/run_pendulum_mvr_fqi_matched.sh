#!/usr/bin/env bash
# Control: MVR+FQI (learned-model data, 60 queries) at FQI's offline budget (5000 x 500 instead of the
# appendix's 2000 x 100), on the artefacts of `results/run_pendulum_paper.sh <seed>`: with
# run_pendulum_fqi_matched.sh it separates the data source from the offline budget.
# Usage: bash results/run_pendulum_mvr_fqi_matched.sh <seed> [threads]  Output: outputs/pendulum_mvrfqi5000/seed_<seed>/
exec bash "$(dirname "$0")/pendulum_seed_ablation.sh" "${1:-0}" "${2:-1}" pendulum_mvrfqi5000 MVR+FQI \
  algo.mvr_fqi.steps=5000 algo.mvr_fqi.batch_size=500
