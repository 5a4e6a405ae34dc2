# SAC (TorchRL SACLoss) on the learned model as behaviour policy; SAC on the true simulator as
# baseline. rl-baselines3-zoo Pendulum-v1 settings.
defaults:
  - base_behavior

kind: sac
sac:
  model_steps: 20000
  true_steps: 10000
  init_random_steps: 100
  batch_size: 256
  lr: 0.001
  hidden: [256, 256]
dataset:
  num_transitions: 1000000
  num_envs: 1000
