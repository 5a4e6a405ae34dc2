"""Hydra entry point of the paper's experiments: ``python -m torchrl_dr.run experiment=<name>``.

Experiments (``torchrl_dr/conf/experiment/``, shipped in the package): ``default`` (a small Pendulum pipeline, what runs with no
arguments), ``smoke`` (every stage, tiny budgets), ``pendulum`` (length perturbation, Figure 1),
``pendulum_action`` (random-action perturbation), ``cartpole`` (force and gravity), ``reacher``
(stiffness with springref 50 and 100). Any key can be overridden (``seed=3``,
``algo.mvr_rfqi.rho=0.5``) and any simulator knob swept at evaluation
(``+eval.perturbations.mass={knob: m, values: [0, 0.5, 1]}``). The config schema is
:class:`torchrl_dr.config.Config`: unknown keys and wrong types fail before any work starts, and
:func:`torchrl_dr.config.validate` rejects invalid choices and ranges.

Outputs go to ``outputs/<name>/seed_<seed>/`` (``results.csv``, ``report.md``, plots,
``timings.json``); rerunning the same command skips finished stages. Sweeps: ``-m`` (multirun),
see the README; ``-m seed=0,1,2 vectorize=[seed]`` runs the three seeds as one job with their
offline FQI / RFQI-TV stages stacked (:mod:`torchrl_dr.sweeps`).
"""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

import torchrl_dr.conf  # noqa: F401  (registers the structured schemas)
from torchrl_dr.config import validate


# config_path is relative to this module: torchrl_dr/conf, inside the installed package.
@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    """Validates ``cfg`` and runs (or resumes) the pipeline in hydra's output directory."""
    validate(cfg)
    hydra_cfg = HydraConfig.get()
    if OmegaConf.select(hydra_cfg, "sweeper.group", default=""):
        # a job of a vectorized sweep: S runs together, each in its own directory
        from torchrl_dr.sweeps import run_group_job

        for summary in run_group_job(cfg, hydra_cfg):
            print(f"\nresults: {summary['results']}\nwall time {summary['wall_s']:.1f} s (its share of the group)",
                  flush=True)
        return
    if len(cfg.vectorize) > 0:
        print(f"[vectorize] vectorize={list(cfg.vectorize)}: this job is a single run (no other run of the "
              "sweep differs from it only in those keys), nothing is stacked", flush=True)
    from torchrl_dr.pipeline.runner import run_pipeline

    run_dir = Path(hydra_cfg.runtime.output_dir)
    summary = run_pipeline(cfg, run_dir)
    print(f"\nresults: {summary['results']}\nwall time {summary['wall_s']:.1f} s, "
          f"peak RSS {summary['peak_rss_mb']:.0f} MB; timings: {run_dir / 'timings.json'}", flush=True)


if __name__ == "__main__":
    main()
