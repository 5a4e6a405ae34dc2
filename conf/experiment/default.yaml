# @package _global_
# The small embedded default (`python -m torchrl_dr.run`, `bash scripts/run_default.sh`): the
# Pendulum pipeline of Figure 1 with every stage and method at reduced budgets (a few minutes on
# 2 CPU cores). MVR uses the paper's full budget of 60 queries.
defaults:
  - override /env: pendulum
  - override /collector: mvr
  - override /behavior: sac
  - override /algo: pendulum_length
  - override /eval: pendulum_length

name: default
collector:
  budget: 60
behavior:
  sac:
    model_steps: 2000
    true_steps: 2000
  dataset:
    num_transitions: 50000
    num_envs: 250  # 50000 / 250 = 200 steps: one full Pendulum episode each (H = 200)
algo:
  mvr_rfqi: {steps: 500, batch_size: 100}
  mvr_fqi: {steps: 500, batch_size: 100}
  rfqi: {steps: 500, batch_size: 100}
  fqi: {steps: 500, batch_size: 100}
eval:
  episodes: 10
  perturbations:
    length:
      values: [-0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
