name: planners_reacher
seed: 1
artefact_dir: ''
num_threads: 1
progress: false
env:
  name: reacher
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
  budget: 2000
  num_candidates: 4096
  queries_per_batch: 1
  pool_refresh_every: null
  refine_top: 0
  refine_steps: 20
behavior:
  kind: sac
  sac:
    model_steps: 1000000
    true_steps: 1000000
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
    steps: 10000
    batch_size: 500
    rho: 0.5
    divergence: tv
    k_samples: 0
    epsilon: 0.3
    tv_target: closed_form
    tv_floor: state_sample
    tv_floor_quantile: 0.0
    tv_floor_states: 1024
    tv_floor_every: 100
    num_target_actions_per_sample: null
  mvr_fqi:
    enabled: true
    data: model
    robust: false
    steps: 20000
    batch_size: 500
    rho: 0.5
    divergence: tv
    k_samples: 0
    epsilon: 0.3
    tv_target: closed_form
    tv_floor: state_sample
    tv_floor_quantile: 0.0
    tv_floor_states: 1024
    tv_floor_every: 100
    num_target_actions_per_sample: null
  rfqi:
    enabled: true
    data: simulator
    robust: true
    steps: 40000
    batch_size: 500
    rho: 0.1
    divergence: tv
    k_samples: 0
    epsilon: 0.3
    tv_target: closed_form
    tv_floor: state_sample
    tv_floor_quantile: 0.0
    tv_floor_states: 1024
    tv_floor_every: 100
    num_target_actions_per_sample: null
  fqi:
    enabled: true
    data: simulator
    robust: false
    steps: 20000
    batch_size: 500
    rho: 0.5
    divergence: tv
    k_samples: 0
    epsilon: 0.3
    tv_target: closed_form
    tv_floor: state_sample
    tv_floor_quantile: 0.0
    tv_floor_states: 1024
    tv_floor_every: 100
    num_target_actions_per_sample: null
  mvr_rfvi:
    enabled: true
    robust: true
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
    gamma: 0.95
    num_samples: 4
    epistemic_beta: 0.0
    value: mlp
    grid_points:
    - 31
    mlp_hidden:
    - 256
    - 256
    mlp_epochs: 3
    mlp_lr: 0.001
    mlp_batch_size: 256
    iterations: 40
    states_per_iteration: 1000
    policy_state_fraction: 0.5
    policy_refresh_every: 10
    policy_rollouts: 32
    num_actions: 7
    route: greedy
    cem:
      horizon: 15
      num_candidates: 30
      top_k: 6
      iterations: 5
    floor_states: 4096
    checkpoint_every: 10
    tag: ''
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
    gamma: 0.95
    num_samples: 4
    epistemic_beta: 0.0
    value: mlp
    grid_points:
    - 31
    mlp_hidden:
    - 256
    - 256
    mlp_epochs: 3
    mlp_lr: 0.001
    mlp_batch_size: 256
    iterations: 40
    states_per_iteration: 1000
    policy_state_fraction: 0.5
    policy_refresh_every: 10
    policy_rollouts: 32
    num_actions: 7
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
  target_update: hard
  target_update_period: 200
  angle_features: true
  log_every: 100
  checkpoint_every: 1000
  loss_kwargs: {}
eval:
  episodes: 20
  perturbations:
    stiffness_springref50:
      knob: stiffness0,stiffness1
      mode: absolute
      values:
      - 0.0
      - 10.0
      - 20.0
      - 30.0
      - 40.0
      - 50.0
      - 60.0
      - 70.0
      - 80.0
      - 90.0
      - 100.0
      fixed:
        springref0: 50.0
        springref1: 50.0
    stiffness_springref100:
      knob: stiffness0,stiffness1
      mode: absolute
      values:
      - 0.0
      - 10.0
      - 20.0
      - 30.0
      - 40.0
      - 50.0
      - 60.0
      - 70.0
      - 80.0
      - 90.0
      - 100.0
      fixed:
        springref0: 100.0
        springref1: 100.0
  methods:
  - MVR+RFVI
  - MVR+FVI
  plot: true
  policy_samples: 10
  zero_action: true
logger:
  backend: csv
  log_dir: ''
  project: torchrl_dr
  offline: true
