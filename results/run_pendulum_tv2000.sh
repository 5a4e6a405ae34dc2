#!/usr/bin/env bash
# Control for results/run_pendulum_divergences.sh: MVR+RFQI with the main runs' single-sample TV
# target (dual network) at the K-sample runs' budget (2000 x 100, rho 0.3), same artefacts.
# Usage: bash results/run_pendulum_tv2000.sh <seed> [threads]  Output: outputs/pendulum_tv2000/seed_<seed>/
exec bash "$(dirname "$0")/pendulum_seed_ablation.sh" "${1:-0}" "${2:-1}" pendulum_tv2000 MVR+RFQI algo.mvr_rfqi.steps=2000
