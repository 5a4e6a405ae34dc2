# Maximum Variance Reduction (Algorithm 1): query argmax ||sigma_(i-1)(s, a)||_2 over a pool.
defaults:
  - base_collector

strategy: mvr
budget: 60
num_candidates: 1000
