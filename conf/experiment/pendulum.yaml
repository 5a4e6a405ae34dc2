# @package _global_
# Figure 1 (a): Pendulum, length perturbation, every method, the appendix's best hyperparameters
# (Table 3 top). MVR budget 60; SAC 2*10^4 steps on the learned model, 10^4 on the true
# simulator; 10^6 epsilon-greedy transitions per dataset.
defaults:
  - override /env: pendulum
  - override /collector: mvr
  - override /behavior: sac
  - override /algo: pendulum_length
  - override /eval: pendulum_length

name: pendulum
collector:
  budget: 60
