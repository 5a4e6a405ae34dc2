# Local parallel sweeps with the joblib launcher: `python -m torchrl_dr.run -m hydra/launcher=local ...`.
# Two workers for a 2-core machine; each worker runs one torch thread.
defaults:
  - joblib

n_jobs: 2
backend: loky
prefer: processes
