# @package _global_
# Appendix: Pendulum, random-action perturbation (Table 3 bottom).
defaults:
  - override /env: pendulum
  - override /collector: mvr
  - override /behavior: sac
  - override /algo: pendulum_action
  - override /eval: pendulum_action

name: pendulum_action
collector:
  budget: 60
