"""The planner stage: robust fitted value iteration on the learned model (MVR+RFVI / MVR+FVI).

Device: the planner runs on the CPU whatever ``device`` says: its Bellman targets query the GP
f_hat_n beside the CPU simulator's reward, boxes and s_0 sampler (:mod:`torchrl_dr.planners`),
and its key holds no device.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_dr.config import EnvConfig, PlannerConfig
from torchrl_dr.pipeline.stages.common import EnvLike, StageFn, as_record, build_simulator
from torchrl_dr.pipeline.stages.mvr import load_gp_model

__all__ = ["PlannerStageConfig", "planner_stage", "load_planner_policy"]


@dataclass(frozen=True)
class PlannerStageConfig:
    """Settings of one planner stage.

    Attributes:
        planner: the planner's settings (``algo.mvr_rfvi`` / ``algo.mvr_fvi``).
        env: the ``env`` config (reward, boxes, s_0, horizon of the task).
        seed: seed of the fit.
        progress: send progress lines to the stage's ``log``.
    """

    planner: PlannerConfig
    env: EnvConfig
    seed: int
    progress: bool = False

    @classmethod
    def from_config(cls, cfg: DictConfig, name: str, seed: int) -> "PlannerStageConfig":
        """The settings of planner ``name`` (``algo.<name>``) from the root config, with the fit's ``seed``."""
        return cls(planner=OmegaConf.to_object(cfg.algo[name]), env=OmegaConf.to_object(cfg.env), seed=int(seed),
                   progress=bool(cfg.progress))


def planner_stage(mvr_path: Path, config: PlannerStageConfig, log: Callable[[str], None] | None = None) -> StageFn:
    """Stage: robust fitted value iteration on f_hat_n; writes ``planner.pt``.

    The planner queries only the learned model: the stage's ``queries`` are 0 (the method's
    ``queries`` are MVR's). Checkpoints of every fit live in the work directory, so a killed
    stage resumes where it stopped.

    Args:
        mvr_path: the MVR artefact (the GP).
        config: the stage's settings.
        log: progress callable (used when ``config.progress``).

    Returns:
        The stage function; ``meta`` holds ``queries`` (0) and the fit's info.

    Raises:
        RuntimeError: (when run) the planner queried the true simulator.
    """
    settings = as_record(config.planner)

    def run(out: Path, work: Path) -> dict[str, Any]:
        from torchrl_dr.planners import fit_planner, save_planner

        model = load_gp_model(mvr_path, config.env)
        sim = build_simulator(config.env)
        planner, info = fit_planner(model, sim, settings, config.seed, work_dir=work,
                                    log=log if config.progress else None)
        save_planner(planner, info, out)
        if sim.num_queries:
            raise RuntimeError(f"the planner queried the true simulator {sim.num_queries} times; it must not")
        return {"queries": 0, **info}

    return run


def load_planner_policy(path: Path, mvr_path: Path, env_cfg: EnvLike, settings: Any, seed: int):
    """The TorchRL policy (``observation`` -> ``action``) of a planner saved by :func:`planner_stage`.

    Args:
        path: the planner's artefact directory.
        mvr_path: the MVR artefact it was fitted on.
        env_cfg: the ``env`` config.
        settings: the planner's settings (``PlannerConfig`` or a mapping of its fields).
        seed: the fit's seed.

    Returns:
        A ``TensorDictModule`` (on the CPU).
    """
    from torchrl_dr.planners import as_tensordict_policy, load_planner

    model = load_gp_model(mvr_path, env_cfg)
    _, policy = load_planner(model, build_simulator(env_cfg), as_record(settings), seed, path)
    return as_tensordict_policy(policy)
