# CEM MPC (TorchRL CEMPlanner), iCEM settings of the paper's Cartpole runs:
# 30 samples x 5 iterations x horizon 15 = 2250 model queries per step.
defaults:
  - base_behavior

kind: mpc
mpc:
  num_candidates: 30
  planning_horizon: 15
  top_k: 6
  optim_steps: 5
dataset:
  num_transitions: 1000000
  num_envs: 1000
