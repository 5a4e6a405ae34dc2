# @package _global_
# Figure 1 (c) and appendix: Reacher, arm-joint stiffness 0..100 with springref 50 and 100
# (Table 5). MVR budget 2000; SAC 10^6 steps on the learned model and on the true simulator.
defaults:
  - override /env: reacher
  - override /collector: mvr
  - override /behavior: sac
  - override /algo: reacher
  - override /eval: reacher

name: reacher
collector:
  budget: 2000
  num_candidates: 4096
behavior:
  sac:
    model_steps: 1000000
    true_steps: 1000000
