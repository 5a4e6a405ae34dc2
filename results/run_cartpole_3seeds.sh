#!/usr/bin/env bash
# Cartpole swing-up (force magnitude and gravity, Figure 1b / Table 4), 3 seeds in session 2.
# As in the paper: MVR budget 150; CEM MPC (30 samples x 5 iterations x horizon 15 = 2250 queries per
# step) on the learned model (behaviour policy) and on the true simulator (baseline, data of RFQI/FQI);
# 10^5 epsilon-greedy transitions per dataset (epsilon 0.3); rho 0.5 (MVR+RFQI) / 0.3 (RFQI), TV sets;
# 9 + 9 perturbation values x 20 episodes.
# Reduced (CPU budget: one seed at the paper's offline steps is ~95 min of one core, dominated by
# MVR+FQI's 50 000 updates): MVR+RFQI 1000 x 500 (paper 5000 x 500), MVR+FQI 3000 x 100 (paper
# 50 000 x 100), RFQI 3000 x 100 (paper 5000 x 100), FQI 3000 x 100 (paper 10 000 x 100).
# Usage: bash results/run_cartpole_3seeds.sh <seed> [threads]   Output: outputs/cartpole_3s/seed_<seed>/
exec bash "$(dirname "$0")/run_seed.sh" cartpole cartpole_3s "${1:-0}" "${2:-1}" \
  algo.mvr_rfqi.steps=1000 algo.mvr_fqi.steps=3000 algo.rfqi.steps=3000 algo.fqi.steps=3000
