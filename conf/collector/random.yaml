# Uniform random queries (the ablation of MVR).
defaults:
  - base_collector

strategy: random
budget: 60
num_candidates: 1000
