"""The planner stage: robust fitted value iteration on the learned model (MVR+RFVI / MVR+FVI).

Device: the planner runs on ``device``: the GP f_hat_n is loaded there, and the planner's value
function, its dynamics calls (the GP's mean / std), its Bellman targets and its policies compute
there (:mod:`torchrl_dr.planners`), with the simulator's reward evaluated on device tensors. Its
random draws (states over S, s_0, next-state noise, CEM candidates) come from CPU generators and
are moved to the device, so every device draws the same numbers; the simulator itself stays on
the CPU and is never queried. The saved planner is device-free (CPU tensors, read back with
``map_location="cpu"``); :func:`load_planner_policy` rebuilds it on a given device, and the
runner wraps that policy with :func:`torchrl_dr.modules.on_device` for the CPU evaluation envs.
The runner adds the device to the planner key off the CPU only
(:func:`~torchrl_dr.pipeline.stages.common.device_key`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModule

from torchrl_dr.eval.harness import EvalMethod
from torchrl_dr.modules import on_device
from torchrl_dr.pipeline import keys
from torchrl_dr.pipeline.artefacts import Artefact
from torchrl_dr.pipeline.config import PLANNER_LABELS, EnvConfig, PlannerConfig
from torchrl_dr.pipeline.stages.common import EnvLike, StageFn, as_record, build_simulator, stage_seed
from torchrl_dr.pipeline.stages.mvr import load_gp_model, mean_kernel_of
from torchrl_dr.pipeline.stages.plan import ArtefactRef, RunContext, Stackable, StagePlan, plain

__all__ = ["PlannerStageConfig", "planner_stage", "load_planner_policy", "planner_plans", "planner_label"]


@dataclass(frozen=True)
class PlannerStageConfig:
    """Settings of one planner stage.

    Attributes:
        planner: the planner's settings (``algo.mvr_rfvi`` / ``algo.mvr_fvi``).
        env: the ``env`` config (reward, boxes, s_0, horizon of the task).
        seed: seed of the fit.
        progress: send progress lines to the stage's ``log``.
        device: where the GP, the value function and the backups live.
        mean_kernel: how the GP evaluates its mean (``model.mean_kernel``).
    """

    planner: PlannerConfig
    env: EnvConfig
    seed: int
    progress: bool = False
    device: str = "cpu"
    mean_kernel: str = "tiled"

    @classmethod
    def from_config(cls, cfg: DictConfig, name: str, seed: int) -> "PlannerStageConfig":
        """The settings of planner ``name`` (``algo.<name>``) from the root config, with the fit's ``seed``."""
        return cls(planner=OmegaConf.to_object(cfg.algo[name]), env=OmegaConf.to_object(cfg.env), seed=int(seed),
                   progress=bool(cfg.progress), device=str(cfg.device) if "device" in cfg else "cpu",
                   mean_kernel=mean_kernel_of(cfg))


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

        model = load_gp_model(mvr_path, config.env, config.device, config.mean_kernel)  # on the model's device
        sim = build_simulator(config.env)
        planner, info = fit_planner(model, sim, settings, config.seed, work_dir=work,
                                    log=log if config.progress else None)
        save_planner(planner, info, out)
        if sim.num_queries:
            raise RuntimeError(f"the planner queried the true simulator {sim.num_queries} times; it must not")
        return {"queries": 0, **info}

    return run


def load_planner_policy(path: Path, mvr_path: Path, env_cfg: EnvLike, settings: Any, seed: int,
                        device: str | torch.device = "cpu", mean_kernel: str = "tiled") -> TensorDictModule:
    """The TorchRL policy (``observation`` -> ``action``) of a planner saved by :func:`planner_stage`.

    Args:
        path: the planner's artefact directory.
        mvr_path: the MVR artefact it was fitted on.
        env_cfg: the ``env`` config.
        settings: the planner's settings (``PlannerConfig`` or a mapping of its fields).
        seed: the fit's seed.
        device: where the GP, the planner and its policy live and compute (any device, whatever
            device fitted it: the artefacts are device-free). The policy returns its actions on
            the device of the observations it is given; wrap it with
            :func:`torchrl_dr.modules.on_device` to move CPU observations to ``device`` first.
        mean_kernel: how the GP evaluates its mean (``model.mean_kernel``).

    Returns:
        A ``TensorDictModule`` (on ``device``).
    """
    from torchrl_dr.planners import as_tensordict_policy, load_planner

    model = load_gp_model(mvr_path, env_cfg, device, mean_kernel)
    _, policy = load_planner(model, build_simulator(env_cfg), as_record(settings), seed, path)
    return as_tensordict_policy(policy)


def planner_label(name: str, settings: Any) -> str:
    """The evaluation label of planner ``name`` (``algo.<name>``), with its tag if it has one."""
    return PLANNER_LABELS[name] + (f" [{settings.tag}]" if settings.tag else "")


def planner_plans(ctx: RunContext, resolved: Mapping[str, ArtefactRef]) -> list[StagePlan]:
    """The run's ``planner_<name>`` stages: MVR+RFVI / MVR+FVI fitted on f_hat_n (no data, no query
    beyond MVR's).

    All are stackable (stacking point ``planner``); each plan's ``evaluated`` loads the planner's
    policy, its ``queries`` MVR's plus the stage's own (0).

    Args:
        ctx: the run.
        resolved: the artefacts of earlier stages (``mvr``).

    Returns:
        The plans, named by the planner's config key.
    """
    cfg, seed, mvr = ctx.cfg, ctx.seed, resolved["mvr"]
    plans = []
    for name, p in ctx.planners.items():
        config = PlannerStageConfig.from_config(cfg, name, stage_seed(seed, "planner", name))
        key = keys.planner_stage_key(mvr.key_hash, plain(p), seed, ctx.on_dev)
        plans.append(StagePlan(f"planner_{name}", key, {"mvr": mvr}, planner_stage(mvr.path, config, ctx.log),
                               name=name, stackable=Stackable("planner", config),
                               evaluated=_evaluated(ctx, planner_label(name, p), mvr, config)))
    return plans


def _evaluated(ctx: RunContext, label: str, mvr: ArtefactRef, config: PlannerStageConfig) -> Callable[[Artefact], EvalMethod]:
    """``artefact -> EvalMethod`` of a fitted planner."""
    def method(art: Artefact) -> EvalMethod:
        policy = load_planner_policy(art.path, mvr.path, ctx.env_cfg, config.planner, config.seed, ctx.device,
                                     config.mean_kernel)
        return EvalMethod(label, on_device(policy, ctx.device), queries=mvr.queries + art.queries)
    return method
