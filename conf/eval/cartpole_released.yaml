# The authors' released evaluation of Cartpole (rsshyam/MVR-RFQI, RFQI/eval_rfqi.py,
# perturbed_env/pilcocartpole_perturbed.py): every episode calls reset(force_mag=...,
# init_angle_mag=0.2), whose other arguments fall back to the reset defaults l = 0.5, g = 9.8,
# so the evaluation's nominal model is itself shifted from training's (l = 0.6, g = 9.82; training,
# data and MPC's planning model stay there). Start near upright: x, x_dot ~ N(0, 0.02^2),
# theta ~ U(-0.2, 0.2), theta_dot ~ U(-0.05, 0.05) (theta = 0 upright). Grids around the
# evaluation nominal, step 0.1 (the released grids, not coarsened): force_mag = 10 (1 + p),
# p = -0.8 ... 3.9; g = 9.8 (1 + p), p = -1.0 ... 2.9; l = 0.5 (1 + p), p = -0.8 ... 3.9.
# 20 episodes of 25 steps.
defaults:
  - base_eval

episodes: 20
protocol: released_code
nominal: {pole_length: 0.5, g: 9.8}
start:
  x: {normal: [0.0, 0.02]}
  x_dot: {normal: [0.0, 0.02]}
  theta: {uniform: [-0.2, 0.2]}
  theta_dot: {uniform: [-0.05, 0.05]}
perturbations:
  force_mag_released:
    knob: force_mag
    mode: relative
    values: [-0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.1, 2.2, 2.3, 2.4, 2.5, 2.6, 2.7, 2.8, 2.9, 3.0, 3.1, 3.2, 3.3, 3.4, 3.5, 3.6, 3.7, 3.8, 3.9]
  gravity_released:
    knob: g
    mode: relative
    values: [-1.0, -0.9, -0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.1, 2.2, 2.3, 2.4, 2.5, 2.6, 2.7, 2.8, 2.9]
  pole_length_released:
    knob: pole_length
    mode: relative
    values: [-0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.1, 2.2, 2.3, 2.4, 2.5, 2.6, 2.7, 2.8, 2.9, 3.0, 3.1, 3.2, 3.3, 3.4, 3.5, 3.6, 3.7, 3.8, 3.9]
