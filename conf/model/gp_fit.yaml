# Same GP, hyperparameters refitted by ML-II (gpytorch) on random transitions first.
defaults:
  - base_model

hyperparameters: fit
fit_points: 1500
noise_std: null  # the hyperparameter set's (0.01)

project_to_state_box: true
# how the mean mu_n is evaluated: tiled (torch, any device) or native (fused C kernel, CPU, ~2.3x faster)
mean_kernel: tiled
