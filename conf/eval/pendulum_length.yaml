# Figure 1 (a): Pendulum length l = nominal * (1 + p).
defaults:
  - base_eval

episodes: 20
perturbations:
  length:
    knob: l
    mode: relative
    values: [-0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
