# Figure 1 (b) and appendix: Cartpole actuation force (up to +300 %) and gravity (-100 % to +100 %).
defaults:
  - base_eval

episodes: 20
perturbations:
  force_mag:
    knob: force_mag
    mode: relative
    values: [-0.5, -0.25, 0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
  gravity:
    knob: g
    mode: relative
    values: [-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0]
