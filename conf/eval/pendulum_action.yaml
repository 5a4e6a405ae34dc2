# Appendix: Pendulum random-action perturbation, probability e from 0 to 1.
defaults:
  - base_eval

episodes: 20
perturbations:
  random_action:
    knob: random_action
    values: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
