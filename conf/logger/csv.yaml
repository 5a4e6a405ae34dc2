# TorchRL CSVLogger: one CSV per scalar in each training stage's artefact (logs/train/scalars/).
defaults:
  - base_logger

backend: csv
