#!/usr/bin/env bash
# Pendulum (length perturbation, Figure 1a / Table 3 top) at the paper's settings: nothing reduced.
# MVR budget 60; SAC 2*10^4 steps on the learned model (behaviour policy) and 10^4 on the true
# simulator (baseline); 10^6 epsilon-greedy transitions per dataset (epsilon 0.5); MVR+RFQI 5000x100
# (TV, rho 0.3), MVR+FQI 2000x100, RFQI 2000x100 (TV, rho 0.9), FQI 5000x500; 16 lengths x 20 episodes.
# Usage: bash results/run_pendulum_paper.sh <seed> [threads] [extra overrides]
#   (seed 0 ran with 2 threads alone on the machine: the issue-5 timing; seeds 1 and 2 ran side by
#   side with 1 thread each.)  Output: outputs/pendulum_paper/seed_<seed>/
set -e
SEED=${1:-0}
THREADS=${2:-2}
shift 2 || shift || true
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run experiment=pendulum name=pendulum_paper seed=$SEED num_threads=$THREADS \
  progress=false "$@"
