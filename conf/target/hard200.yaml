# @package algo
# Hard target copies every 200 updates (N / 200 backups: 10 in 2000 updates, like Polyak 0.005).
# The offline-chain study's first default (seed 0's best MVR+FQI nominal), kept as a preset; the
# default schedule is the appendix's Polyak 0.005 (chosen on 3 seeds).
# Select it with `+target=hard200`.
target_update: hard
target_update_period: 200
