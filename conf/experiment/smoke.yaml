# @package _global_
# Every stage with tiny budgets (used by the tests; well under 3 minutes on 2 cores):
# MVR -> SAC on the learned model -> datasets (one with K = 4 next-state samples) ->
# MVR+RFQI (K-sample KL), MVR+FQI, RFQI (single-sample TV), FQI -> SAC baseline; MVR+RFVI and
# MVR+FVI planning on the learned model -> evaluation (with the zero-action reference) on a knob
# and on the random-action perturbation -> report.
defaults:
  - override /env: pendulum
  - override /collector: mvr
  - override /behavior: sac
  - override /algo: pendulum_length
  - override /eval: pendulum_length

name: smoke
progress: false
collector:
  budget: 20
  num_candidates: 200
behavior:
  sac:
    model_steps: 100
    true_steps: 100
    init_random_steps: 50
    batch_size: 32
    hidden: [32, 32]
  dataset:
    num_transitions: 2000
    num_envs: 100
algo:
  mvr_rfqi: {steps: 20, batch_size: 32, divergence: kl, rho: 0.3, k_samples: 4, epsilon: 0.5}
  mvr_fqi: {steps: 20, batch_size: 32, epsilon: 0.5}
  rfqi: {steps: 20, batch_size: 32, divergence: tv, rho: 0.5, k_samples: 0, epsilon: 0.3}
  fqi: {steps: 20, batch_size: 32, epsilon: 0.3}
  mvr_rfvi: {grid_points: [7], iterations: 3, states_per_iteration: 64, num_samples: 4, num_actions: 3, floor_states: 64}
  mvr_fvi: {grid_points: [7], iterations: 3, states_per_iteration: 64, num_samples: 4, num_actions: 3}
eval:
  episodes: 2
  perturbations:
    length:
      knob: l
      values: [0.0, 0.5]
    random_action:
      knob: random_action
      values: [0.5]
