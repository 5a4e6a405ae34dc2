# TorchRL WandbLogger in offline mode: runs under <run_dir>/logs/wandb (or log_dir); upload later
# with `wandb sync`. Needs the wandb package (pip install "torchrl_dr[wandb]").
defaults:
  - base_logger

backend: wandb
log_dir: ""
project: torchrl_dr
offline: true
