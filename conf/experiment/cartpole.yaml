# @package _global_
# Figure 1 (b) and appendix: Cartpole swing-up, force magnitude and gravity (Table 4).
# MVR budget 150; CEM MPC (iCEM settings, 2250 queries a step) on the learned model as
# behaviour policy and on the true simulator as baseline; 10^5 transitions per dataset
# (the paper's Table 2 counts 10^5 * 2250 planning queries for RFQI / FQI).
defaults:
  - override /env: cartpole
  - override /collector: mvr
  - override /behavior: mpc
  - override /algo: cartpole
  - override /eval: cartpole

name: cartpole
collector:
  budget: 150
behavior:
  dataset:
    num_transitions: 100000
    num_envs: 1000
