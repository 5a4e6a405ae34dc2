name: rfvi_calibrated_pendulum
seed: 0
artefact_dir: outputs/planners_pendulum/seed_0/artefacts
num_threads: 1
progress: false
env:
  name: pendulum
  params: {}
  noise_std: 0.0
model:
  hyperparameters: paper
  fit_points: 1500
  fit_iterations: 200
  noise_std: null
  project_to_state_box: true
collector:
  strategy: mvr
  budget: 60
  num_candidates: 1000
  queries_per_batch: 1
  pool_refresh_every: null
  refine_top: 0
  refine_steps: 20
behavior:
  kind: sac
  sac:
    model_steps: 20000
    true_steps: 10000
    init_random_steps: 100
    frames_per_batch: 50
    utd_ratio: 1.0
    batch_size: 256
    buffer_size: 1000000
    lr: 0.001
    hidden:
    - 256
    - 256
    gamma: 0.99
    tau: 0.005
    checkpoint_every: 10000
    num_envs: 1
  mpc:
    num_candidates: 30
    planning_horizon: 15
    top_k: 6
    optim_steps: 5
  dataset:
    num_transitions: 1000000
    num_envs: 1000
    model_mode: mean
    include_model_std: false
algo:
  mvr_rfqi:
    enabled: true
    data: model
    robust: true
    steps: 5000
    batch_size: 100
    rho: 0.3
    divergence: tv
    k_samples: 0
    epsilon: 0.5
  mvr_fqi:
    enabled: true
    data: model
    robust: false
    steps: 2000
    batch_size: 100
    rho: 0.5
    divergence: tv
    k_samples: 0
    epsilon: 0.5
  rfqi:
    enabled: true
    data: simulator
    robust: true
    steps: 2000
    batch_size: 100
    rho: 0.9
    divergence: tv
    k_samples: 0
    epsilon: 0.5
  fqi:
    enabled: true
    data: simulator
    robust: false
    steps: 5000
    batch_size: 500
    rho: 0.5
    divergence: tv
    k_samples: 0
    epsilon: 0.5
  mvr_rfvi:
    enabled: true
    robust: true
    target: ksample
    divergence: kl
    rho: 0.1
    radius_rule: calibrated
    radius_grid:
    - 0.02
    - 0.05
    - 0.1
    - 0.2
    - 0.5
    price_fraction: 0.2
    price_episodes: 16
    calibration_delta: 0.05
    gamma: 0.98
    num_samples: 16
    epistemic_beta: 0.0
    value: grid
    grid_points:
    - 31
    mlp_hidden:
    - 256
    - 256
    mlp_epochs: 5
    mlp_lr: 0.001
    mlp_batch_size: 256
    iterations: 80
    states_per_iteration: 1000
    policy_state_fraction: 0.0
    policy_refresh_every: 10
    policy_rollouts: 64
    num_actions: 11
    route: greedy
    cem:
      horizon: 15
      num_candidates: 30
      top_k: 6
      iterations: 5
    floor_states: 4096
    checkpoint_every: 10
    tag: calibrated
  mvr_fvi:
    enabled: true
    robust: false
    target: ksample
    divergence: kl
    rho: 0.1
    radius_rule: fixed
    radius_grid:
    - 0.02
    - 0.05
    - 0.1
    - 0.2
    - 0.5
    price_fraction: 0.2
    price_episodes: 16
    calibration_delta: 0.05
    gamma: 0.98
    num_samples: 16
    epistemic_beta: 0.0
    value: grid
    grid_points:
    - 31
    mlp_hidden:
    - 256
    - 256
    mlp_epochs: 5
    mlp_lr: 0.001
    mlp_batch_size: 256
    iterations: 80
    states_per_iteration: 1000
    policy_state_fraction: 0.0
    policy_refresh_every: 10
    policy_rollouts: 64
    num_actions: 11
    route: greedy
    cem:
      horizon: 15
      num_candidates: 30
      top_k: 6
      iterations: 5
    floor_states: 4096
    checkpoint_every: 10
    tag: ''
  gamma: 0.99
  lr: 0.001
  tau: 0.005
  log_every: 100
  checkpoint_every: 1000
  loss_kwargs: {}
eval:
  episodes: 20
  perturbations:
    length:
      knob: l
      mode: relative
      values:
      - -0.5
      - -0.4
      - -0.3
      - -0.2
      - -0.1
      - 0.0
      - 0.1
      - 0.2
      - 0.3
      - 0.4
      - 0.5
      - 0.6
      - 0.7
      - 0.8
      - 0.9
      - 1.0
  methods:
  - MVR+RFVI
  plot: true
  policy_samples: 10
  zero_action: true
logger:
  backend: csv
  log_dir: ''
  project: torchrl_dr
  offline: true
