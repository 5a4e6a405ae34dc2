# SLURM sweeps with the submitit launcher (pip install "torchrl_dr[slurm]"):
# `python -m torchrl_dr.run -m hydra/launcher=slurm hydra.launcher.partition=<p> ...`.
defaults:
  - submitit_slurm

timeout_min: 240
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
array_parallelism: 64
