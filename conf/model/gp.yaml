# Independent exact GPs on normalised state deltas, the paper's fixed hyperparameters.
defaults:
  - base_model

hyperparameters: paper
noise_std: null  # the hyperparameter set's (0.01)

project_to_state_box: true
