#!/usr/bin/env bash
# Cartpole swing-up (force magnitude and gravity, Figure 1b / Table 4) at the reduced budgets of
# results/session1_reduced (session 1). Reduced vs the paper (CPU budget; CEM MPC on the GP costs ~100 s per step of
# 1000 parallel episodes here): 5000 epsilon-greedy transitions per dataset = 200 full episodes of 25 steps (paper 10^5); every
# offline method 1000 updates at batch 100 (paper: MVR+RFQI 5000x500, MVR+FQI 50000x100,
# RFQI 5000x100, FQI 10000x100); 5 episodes per perturbation value (paper 20).
# As in the paper: MVR budget 150, CEM MPC (30 samples x 5 iterations x horizon 15 = 2250 queries per
# step) on the learned model (behaviour policy) and on the true simulator (baseline, data of RFQI/FQI),
# epsilon 0.3, rho 0.5 (MVR+RFQI) / 0.3 (RFQI), TV sets.
set -e
SEED=${1:-0}
shift || true
exec .venv/bin/python -m torchrl_dr.run experiment=cartpole name=cartpole_r seed=$SEED num_threads=1 \
  behavior.dataset.num_transitions=5000 behavior.dataset.num_envs=200 \
  algo.mvr_rfqi.steps=1000 algo.mvr_rfqi.batch_size=100 algo.mvr_fqi.steps=1000 \
  algo.rfqi.steps=1000 algo.fqi.steps=1000 eval.episodes=5 "$@"
