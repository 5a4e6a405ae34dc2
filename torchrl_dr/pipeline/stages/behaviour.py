"""The behaviour policies and the online baselines: the SAC stage and CEM MPC.

SAC (TorchRL ``SACLoss``, :func:`torchrl_dr.trainers.sac.train_sac`) is trained on an env: the
learned model for the behaviour policy of MVR+RFQI / MVR+FQI, P^o for the SAC baseline (and the
data of RFQI / FQI). A stacked group trains the SAC stages of its runs together instead
(:func:`torchrl_dr.pipeline.stacking.run_stacked_sac`, the same files). CEM MPC needs no training: :func:`make_mpc_policy` plans in the env it is
given.

Device: SAC's networks, loss and updates run on ``device``. The learned env of the behaviour
policy steps on ``device`` too (the runner loads its GP there); P^o stays on the CPU and
observations / actions cross at the boundary. The replay buffer stays on the CPU, and
``actor.pt`` holds CPU tensors. CEM plans in its (CPU) env and runs on the CPU.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor
from torchrl.record.loggers import Logger

from torchrl_dr.checkpointing import check_state_dict, load_tensors, save_atomic, tensors_to
from torchrl_dr.loggers import restart_logs_without_checkpoint
from torchrl_dr.pipeline.config import MPCConfig, SACConfig
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.modules import MPCPolicy, make_sac_actor
from torchrl_dr.envs import PlanningSimulatorEnv
from torchrl_dr.modules import on_device
from torchrl_dr.pipeline import keys
from torchrl_dr.pipeline.artefacts import Artefact
from torchrl_dr.pipeline.stages.common import StageConfig, StageFn, projected_fraction, stage_seed
from torchrl_dr.pipeline.stages.mvr import learned_env
from torchrl_dr.pipeline.stages.plan import ArtefactRef, RunContext, Stackable, StagePlan, plain
from torchrl_dr.trainers.sac import train_sac

__all__ = ["SACStageConfig", "sac_stage", "load_sac_actor", "make_mpc_policy", "behaviour_plans", "behaviour_policy",
           "behaviour_hash", "sac_policy"]


@dataclass(frozen=True, kw_only=True)
class SACStageConfig(StageConfig):
    """Settings of one SAC stage (and ``seed``: of torch's global generator, SAC's exploration and
    replay sampling; ``device``, ``progress``: :class:`~torchrl_dr.pipeline.stages.common.StageConfig`).

    Attributes:
        sac: SAC's hyperparameters (``behavior.sac``).
        steps: environment steps to train for (``model_steps`` or ``true_steps``).
    """

    sac: SACConfig
    steps: int

    @classmethod
    def from_config(cls, cfg: DictConfig, steps: int, seed: int) -> "SACStageConfig":
        """The stage's settings from the root config, for ``steps`` steps and the stage's ``seed``."""
        return cls.from_root(cfg, seed, sac=OmegaConf.to_object(cfg.behavior.sac), steps=int(steps))


def sac_stage(env_factory: Callable[[], tuple[EnvBase, Simulator]], config: SACStageConfig,
              log: Callable[[str], None] | None = None,
              logger_factory: Callable[[Path], Logger | None] | None = None) -> StageFn:
    """Stage: SAC (TorchRL ``SACLoss``) for ``config.steps`` environment steps; writes ``actor.pt``.

    Args:
        env_factory: returns ``(env, true_sim)``; the stage's ``queries`` are
            ``true_sim.num_queries`` afterwards (0 for the learned model, ``steps`` on P^o).
        config: the stage's settings.
        log: progress callable (used when ``config.progress``).
        logger_factory: ``artefact_dir -> Logger`` receiving SAC's scalars (see
            :func:`torchrl_dr.loggers.make_logger`); None: no scalar logs.

    Returns:
        The stage function; ``meta`` holds ``queries``, ``projected_fraction`` and
        :func:`~torchrl_dr.trainers.sac.train_sac`'s info (updates, update_s, env_steps,
        final_return).
    """
    sac = config.sac

    def run(out: Path, work: Path) -> dict[str, Any]:
        torch.manual_seed(config.seed)
        env, true_sim = env_factory()
        checkpoint = work / "sac_checkpoint.pt"
        # The CSV logs are written beside the checkpoint, where a killed attempt's rows survive (each
        # attempt gets a fresh ``out``). train_sac rewinds them to the checkpoint it resumes from (or
        # empties them when there is none), and they move into the artefact at the end.
        logs = work / "logs"
        restart_logs_without_checkpoint(logs, checkpoint)  # killed before its first checkpoint: starts over
        logger = logger_factory(work) if logger_factory is not None else None
        before = true_sim.num_queries
        actor, info = train_sac(
            env, config.steps, num_envs=sac.num_envs, init_random_steps=sac.init_random_steps,
            frames_per_batch=sac.frames_per_batch, utd_ratio=sac.utd_ratio, batch_size=sac.batch_size,
            buffer_size=sac.buffer_size, lr=sac.lr, hidden=list(sac.hidden), gamma=sac.gamma, tau=sac.tau,
            progress=log if config.progress else None, checkpoint_path=checkpoint,
            checkpoint_every=sac.checkpoint_every, logger=logger, update_impl=sac.update_impl, device=config.device,
        )
        if logs.is_dir():
            shutil.copytree(logs, out / "logs", dirs_exist_ok=True)
        # device-free: the CPU's state dict as it is, a device's copied to the CPU (loads on any machine)
        save_atomic({"state_dict": tensors_to(actor.state_dict(), "cpu"), "hidden": [int(h) for h in sac.hidden]},
                    out / "actor.pt")
        return {"queries": true_sim.num_queries - before, "projected_fraction": projected_fraction(env), **info}

    return run


def load_sac_actor(path: Path | str, sim: Simulator, device: str | torch.device = "cpu") -> ProbabilisticActor:
    """Rebuilds the SAC actor saved by :func:`sac_stage` for the action box of ``sim``.

    Args:
        path: the SAC stage's artefact directory.
        sim: supplies the state dimension and the action box.
        device: where the actor's parameters go.

    Returns:
        The ``ProbabilisticActor`` (``observation`` -> ``action``).

    Raises:
        ValueError: ``actor.pt`` is missing, corrupt, unsafe, or not a SAC actor record (an entry of
            another shape or dtype than the actor's).
    """
    blob = load_tensors(Path(path) / "actor.pt", "SAC actor artefact")
    if not (isinstance(blob, dict) and {"state_dict", "hidden"} <= set(blob)):
        got = sorted(blob) if isinstance(blob, dict) else type(blob).__name__
        raise ValueError(f"SAC actor artefact {Path(path) / 'actor.pt'} holds {got}; expected 'state_dict' and 'hidden'")
    low, high = sim.action_bounds
    actor = make_sac_actor(sim.state_dim, low.to(device), high.to(device), blob["hidden"]).to(device)
    file = Path(path) / "actor.pt"
    actor.load_state_dict(check_state_dict(blob["state_dict"], actor, file, "SAC actor artefact"))
    return actor


def make_mpc_policy(env: EnvBase, mpc_cfg: Union[MPCConfig, Mapping[str, Any]]) -> MPCPolicy:
    """CEM MPC (TorchRL ``CEMPlanner``) planning in ``env`` with the ``behavior.mpc`` settings.

    Args:
        env: the planning env (the learned model, or ``PlanningSimulatorEnv`` on P^o).
        mpc_cfg: ``MPCConfig``, or a mapping of its fields (checked by building one).

    Returns:
        The ``MPCPolicy``.

    Raises:
        TypeError: a mapping with keys ``MPCConfig`` does not have.
        ValueError: settings ``MPCPolicy`` refuses.
    """
    mpc = mpc_cfg if isinstance(mpc_cfg, MPCConfig) else MPCConfig(**dict(mpc_cfg))
    return MPCPolicy(env, num_candidates=int(mpc.num_candidates), planning_horizon=int(mpc.planning_horizon),
                     top_k=int(mpc.top_k), optim_steps=int(mpc.optim_steps))


# ---------------------------------------------------------------------- plans of a run
def behaviour_plans(ctx: RunContext, resolved: Mapping[str, ArtefactRef]) -> list[StagePlan]:
    """The run's SAC stages: ``behavior_model`` (SAC on f_hat_n, when model data is needed) and
    ``baseline_true`` (SAC on P^o, for the online baseline or data from P^o); none for CEM MPC.

    Both are stackable (a group of runs may train them together, stacking point ``sac``).

    Args:
        ctx: the run.
        resolved: the artefacts of earlier stages (``mvr``).

    Returns:
        The plans, named by their stage.
    """
    if ctx.kind != "sac":
        return []
    cfg, seed, mvr = ctx.cfg, ctx.seed, resolved["mvr"]
    sac_cfg = plain(cfg.behavior.sac)
    plans = []
    if ctx.need_model_policy:
        config = SACStageConfig.from_config(cfg, cfg.behavior.sac.model_steps, stage_seed(seed, "sac", "model"))
        plans.append(_sac_plan(ctx, "behavior_model", keys.behavior_model_stage_key(
            mvr.key_hash, sac_cfg, sac_cfg["model_steps"], seed, ctx.on_dev), {"mvr": mvr},
            lambda: learned_env(ctx, mvr, "mean", "sac", on=ctx.device), config))  # SAC on f_hat: on the device too
    if ctx.need_true_policy:
        config = SACStageConfig.from_config(cfg, cfg.behavior.sac.true_steps, stage_seed(seed, "sac", "true"))
        plans.append(_sac_plan(ctx, "baseline_true", keys.baseline_true_stage_key(
            ctx.env_cfg, seed, sac_cfg, sac_cfg["true_steps"], ctx.on_dev), {}, lambda: ctx.true_env("sac"), config))
    return plans


def _sac_plan(ctx: RunContext, stage: str, key: Mapping[str, Any], upstream: Mapping[str, ArtefactRef],
              env_factory: Callable[[], tuple[EnvBase, Simulator]], config: SACStageConfig) -> StagePlan:
    logger_factory = ctx.logger_for(stage)
    return StagePlan(stage, key, upstream, sac_stage(env_factory, config, ctx.log, logger_factory),
                     stackable=Stackable("sac", config, env_factory, logger_factory))


def sac_policy(ctx: RunContext, art: Artefact) -> Any:
    """The trained SAC actor of a SAC stage's artefact, acting on the run's device for CPU envs."""
    return on_device(load_sac_actor(art.path, ctx.nominal, ctx.device), ctx.device)


def behaviour_policy(ctx: RunContext, source: str,
                     art: Artefact | None) -> Callable[[EnvBase, Simulator], Callable[[Any], Any]]:
    """The behaviour policy factory ``(env, true_sim) -> policy`` of ``source`` (``model`` or ``true``).

    Args:
        ctx: the run.
        source: ``model`` (acting in the learned env) or ``true`` (in P^o).
        art: the source's SAC artefact (None for CEM MPC, which plans in the env it acts in, or in
            a planning copy of P^o).
    """
    def factory(env: EnvBase, sim: Simulator) -> Callable[[Any], Any]:
        if ctx.kind == "sac":
            return sac_policy(ctx, art)
        planner_env = env if source == "model" else PlanningSimulatorEnv(sim, seed=stage_seed(ctx.seed, "mpc"))
        return make_mpc_policy(planner_env, OmegaConf.to_object(ctx.cfg.behavior.mpc))
    return factory


def behaviour_hash(ctx: RunContext, art: ArtefactRef | None) -> str:
    """What a dataset's key holds of its behaviour policy: the SAC artefact's hash, or CEM MPC's settings."""
    return art.key_hash if art is not None else f"mpc:{json.dumps(plain(ctx.cfg.behavior.mpc), sort_keys=True)}"
