#!/usr/bin/env bash
# Cartpole swing-up at the paper's settings, nothing reduced (Figure 1b / Table 4): MVR budget 150,
# CEM MPC (30 samples x 5 iterations x horizon 15) as behaviour policy on the model and as the
# baseline on the true simulator, 10^5 epsilon-greedy transitions per dataset (epsilon 0.3),
# offline updates as Table 4: MVR+RFQI 5000 x 500 (TV, rho 0.5), MVR+FQI 50 000 x 100,
# RFQI 5000 x 100 (TV, rho 0.3), FQI 10 000 x 100; 9 + 9 perturbation values x 20 episodes.
#
# One seed's artefacts live in outputs/cartpole_paper/seed_<seed>/artefacts (shared, content-hashed,
# file-locked), so the methods can train in parallel processes on 2 cores:
#   bash results/run_cartpole_paper.sh <seed> <threads> MVR+FQI     # one method (its own run dir)
#   bash results/run_cartpole_paper.sh <seed> <threads>             # all methods: trains what is
#                                                                   # missing, evaluates, writes results
# Output: outputs/cartpole_paper/seed_<seed>/ (all methods), outputs/cartpole_paper_part_<method>/...
set -e
SEED=$1; THREADS=${2:-1}; METHODS=${3:-}
STORE=outputs/cartpole_paper/seed_$SEED/artefacts
RUN="$(dirname "$0")/run_seed.sh"
if [ -n "$METHODS" ]; then
  exec bash "$RUN" cartpole "cartpole_paper_part_$(echo "$METHODS" | tr -c 'a-zA-Z0-9\n' '_')" "$SEED" "$THREADS" \
    artefact_dir=$STORE "eval.methods=[$METHODS]"
fi
exec bash "$RUN" cartpole cartpole_paper "$SEED" "$THREADS" artefact_dir=$STORE
