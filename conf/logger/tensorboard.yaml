# TorchRL TensorboardLogger: event files under <run_dir>/logs/<stage>/ (or log_dir).
# Needs the tensorboard package (in the test extra).
defaults:
  - base_logger

backend: tensorboard
log_dir: ""
