#!/usr/bin/env bash
# Reacher (arm-joint stiffness 0..100 with springref 50 / 100, Figure 1c / Table 5), 3 seeds in session 2.
# As in the paper: MVR budget 2000 (4096 candidates), epsilon 0.3, rho 0.5 (MVR+RFQI) / 0.1 (RFQI), TV,
# 2 x 11 stiffness values x 20 episodes.
# Reduced (CPU budget: SAC's 10^6 steps alone would take ~7 h of one core at ~26 ms an update):
# SAC 10^4 steps on the learned model and 10^4 on the true simulator (paper 10^6 each); 10^5
# epsilon-greedy transitions per dataset (paper 10^6); every offline method 1000 updates at batch 100
# (paper MVR+RFQI 10 000 x 500, MVR+FQI 20 000 x 500, RFQI 40 000 x 500, FQI 20 000 x 500).
# Usage: bash results/run_reacher_3seeds.sh <seed> [threads]   Output: outputs/reacher_3s/seed_<seed>/
exec bash "$(dirname "$0")/run_seed.sh" reacher reacher_3s "${1:-0}" "${2:-1}" \
  behavior.sac.model_steps=10000 behavior.sac.true_steps=10000 behavior.dataset.num_transitions=100000 \
  algo.mvr_rfqi.steps=1000 algo.mvr_fqi.steps=1000 algo.rfqi.steps=1000 algo.fqi.steps=1000 \
  algo.mvr_rfqi.batch_size=100 algo.mvr_fqi.batch_size=100 algo.rfqi.batch_size=100 algo.fqi.batch_size=100
