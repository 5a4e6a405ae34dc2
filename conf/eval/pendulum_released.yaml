# The authors' released evaluation of Pendulum (rsshyam/MVR-RFQI, RFQI/eval_rfqi.py,
# perturbed_env/pendulum_perturbed.py): every episode starts upright, reset(init_angle_mag=0.05):
# theta, theta_dot ~ U(-0.05, 0.05) (theta = 0 upright), a balancing task; SAC is evaluated the
# same way. Grids: length l = 1 (1 + p), p = -0.8 ... 3.9, and gravity g = 10 (1 + p),
# p = -1.0 ... 2.9, step 0.1 (the released grids, not coarsened); 20 episodes, 200 steps.
defaults:
  - base_eval

episodes: 20
protocol: released_code
start:
  theta: {uniform: [-0.05, 0.05]}
  theta_dot: {uniform: [-0.05, 0.05]}
perturbations:
  length_released:
    knob: l
    mode: relative
    values: [-0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.1, 2.2, 2.3, 2.4, 2.5, 2.6, 2.7, 2.8, 2.9, 3.0, 3.1, 3.2, 3.3, 3.4, 3.5, 3.6, 3.7, 3.8, 3.9]
  gravity_released:
    knob: g
    mode: relative
    values: [-1.0, -0.9, -0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.1, 2.2, 2.3, 2.4, 2.5, 2.6, 2.7, 2.8, 2.9]
