# The authors' released random-action evaluation of Pendulum: the upright start of
# eval=pendulum_released (theta, theta_dot ~ U(-0.05, 0.05)), probability e of a uniform action,
# e = 0, 0.1, ..., 1.0; 20 episodes.
defaults:
  - base_eval

episodes: 20
protocol: released_code
start:
  theta: {uniform: [-0.05, 0.05]}
  theta_dot: {uniform: [-0.05, 0.05]}
perturbations:
  random_action_released:
    knob: random_action
    values: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
