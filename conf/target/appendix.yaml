# @package algo
# The paper appendix's target-network schedule: Polyak averaging with tau = 0.005 every update
# (about N * tau = 10-25 backups in the appendix's N = 2000-5000 updates).
# Select it with `+target=appendix`.
target_update: soft
tau: 0.005
