# Root config of `python -m torchrl_dr.run`. The schema is torchrl_dr.config.Config
# (registered as `base_config`): unknown keys and wrong types fail before any stage runs.
defaults:
  - base_config
  - env: pendulum
  - model: gp
  - collector: mvr
  - behavior: sac
  - algo: pendulum_length
  - eval: pendulum_length
  - logger: csv
  - experiment: default
  - _self_
  # hydra's basic sweeper, plus `stack=[seed]`: jobs differing only in stackable keys run
  # as one job (torchrl_dr.sweeps); without `stack` it is the basic sweeper
  - override hydra/sweeper: stacked

hydra:
  run:
    # the same config maps to the same directory, so a rerun resumes (finished stages are skipped)
    dir: outputs/${name}/seed_${seed}
  sweep:
    dir: multirun/${name}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
        # shared settings of a sweep do not name its job directories
        exclude_keys: [experiment, artefact_dir, eval.methods, hydra/launcher, num_threads, progress, logger, stack,
                       stack_stages]
