#!/usr/bin/env bash
# KL vs chi-square vs TV uncertainty sets at matched radius rho = 0.3 (not in the paper), Pendulum
# length perturbation, on the artefacts of `results/run_pendulum_paper.sh <seed>` (same GP model,
# same SAC behaviour policy on it; only the K-sample dataset and MVR+RFQI are new).
# Exact robust target on K = 8 next-state samples from P_f_hat per (s, a) for all three divergences
# (the dual of each divergence on the K atoms), 3 decoded candidate actions per atom,
# 2000 updates x batch 100 (the paper's MVR+RFQI is 5000 x 100 single-sample TV).
# Usage: bash results/run_pendulum_divergences.sh <seed> [threads]
#   Output: outputs/pendulum_div/<override dir>/ (one run per divergence, sequential hydra multirun).
set -e
SEED=${1:-0}
THREADS=${2:-1}
export OMP_NUM_THREADS=$THREADS
exec .venv/bin/python -m torchrl_dr.run -m experiment=pendulum name=pendulum_div seed=$SEED num_threads=$THREADS \
  progress=false artefact_dir=outputs/pendulum_paper/seed_$SEED/artefacts 'eval.methods=[MVR+RFQI]' \
  algo.mvr_rfqi.k_samples=8 +algo.loss_kwargs.num_target_actions_per_sample=3 algo.mvr_rfqi.steps=2000 \
  algo.mvr_rfqi.rho=0.3 algo.mvr_rfqi.divergence=tv,kl,chi2
