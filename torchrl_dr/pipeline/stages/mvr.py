"""Module 1 of the paper (learn the model): the MVR stage, and the learned env built on its GP.

:func:`mvr_stage` queries the true simulator P^o ``collector.budget`` times by Maximum Variance
Reduction (Algorithm 1) and saves the GP world model f_hat_n; :func:`load_gp_model` rebuilds it
and :func:`make_model_env` wraps it as the learned TorchRL env.

Device: the GP f_hat_n and the collector's variance bookkeeping (V, sigma^2 of the candidate
pool, :mod:`torchrl_dr.collectors`) live on ``device``. The candidate pools come from a CPU
generator and are moved to the device, so every device draws the same pools; the simulator stays
on the CPU and the queried (s, a) cross to it, s' back. The optional ML-II hyperparameter fit
(``model.hyperparameters = fit``, on ``fit_points`` transitions) runs on the CPU before the GP
moves, so it gives the same hyperparameters on every device. The artefact is device-free: the GP is moved back to the CPU before its state
dict is saved, and :func:`load_gp_model` reads it with ``map_location="cpu"``, so an artefact
computed on CUDA loads on a CPU-only machine. The runner adds the device to the MVR key off the
CPU only (:func:`~torchrl_dr.pipeline.stages.common.device_key`), so CPU keys and results are
those of the versions before the setting existed.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase

from torchrl_dr.checkpointing import check_state_dict, load_tensors, save_atomic
from torchrl_dr.pipeline.config import CollectorConfig, EnvConfig, ModelConfig
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.pipeline import keys
from torchrl_dr.pipeline.stages.common import EnvLike, StageFn, build_simulator, stage_seed
from torchrl_dr.pipeline.stages.plan import ArtefactRef, RunContext, StagePlan, plain

if TYPE_CHECKING:
    from torchrl_dr.models import GPDynamicsModel

__all__ = ["MVRStageConfig", "mvr_stage", "load_gp_model", "make_model_env", "learned_env", "mvr_plans"]


@dataclass(frozen=True)
class MVRStageConfig:
    """Settings of the MVR stage.

    Attributes:
        env: the true system P^o (``env`` group).
        model: the GP's settings (``model`` group).
        collector: MVR's settings, its budget n among them (``collector`` group).
        seed: master seed of the run (the stage derives ``stage_seed(seed, "mvr")``).
        progress: show MVR's progress bar.
        device: where the GP and the collector's variance bookkeeping live.
    """

    env: EnvConfig
    model: ModelConfig
    collector: CollectorConfig
    seed: int
    progress: bool = False
    device: str = "cpu"

    @classmethod
    def from_config(cls, cfg: DictConfig) -> "MVRStageConfig":
        """The stage's settings from the root config (a typed ``DictConfig`` of ``Config``)."""
        return cls(env=OmegaConf.to_object(cfg.env), model=OmegaConf.to_object(cfg.model),
                   collector=OmegaConf.to_object(cfg.collector), seed=int(cfg.seed), progress=bool(cfg.progress),
                   device=str(cfg.device) if "device" in cfg else "cpu")


def mvr_stage(config: MVRStageConfig) -> StageFn:
    """Stage: learn f_hat_n with ``collector.budget`` MVR queries of P^o (Algorithm 1).

    Writes ``model.pt`` (the GP's state dict, CPU tensors) and ``transitions.pt`` (the queried
    (s, a, s')). With ``model.hyperparameters = fit`` the GP hyperparameters are first fitted by
    ML-II (on the CPU) on ``fit_points`` uniform random transitions, which count as queries too.
    MVR itself runs on ``config.device`` (see the module docstring).

    Args:
        config: the stage's settings.

    Returns:
        The stage function; its ``meta`` holds ``queries`` (fit + MVR), ``fit_queries``,
        ``mvr_queries``, the first and last max posterior std and the hyperparameter source.
    """
    model_cfg, col, seed = config.model, config.collector, config.seed
    device = torch.device(config.device)

    def run(out: Path, work: Path) -> dict[str, Any]:
        from torchrl_dr.collectors import MVRCollector
        from torchrl_dr.models import GPDynamicsModel

        sim = build_simulator(config.env)
        overrides = {} if model_cfg.noise_std is None else {"noise_std": float(model_cfg.noise_std)}
        model = GPDynamicsModel.from_simulator(sim, hyperparams=sim.name, **overrides)
        hp_info: dict[str, Any] = {"hyperparameters": model_cfg.hyperparameters}
        if model_cfg.hyperparameters == "fit":
            gen = torch.Generator().manual_seed(stage_seed(seed, "gp_fit"))
            n = model_cfg.fit_points
            s_low, s_high = sim.state_bounds
            a_low, a_high = sim.action_bounds
            s = s_low + (s_high - s_low) * torch.rand(n, sim.state_dim, generator=gen)
            a = a_low + (a_high - a_low) * torch.rand(n, sim.action_dim, generator=gen)
            s_next = sim.query(s, a, generator=gen)
            x = model.normalize_input(s, a)
            y = model.normalize_delta(s, s_next)
            fit = model.fit_hyperparameters(x, y, iterations=model_cfg.fit_iterations)
            hp_info["mll"] = float(fit["mll"]) if "mll" in fit else None
        fit_queries = sim.num_queries
        if device.type != "cpu":
            model = model.to(device)  # the collector computes where its model lives
        collector = MVRCollector(
            sim, model, col.budget, strategy=col.strategy, queries_per_batch=col.queries_per_batch,
            num_candidates=col.num_candidates, pool_refresh_every=col.pool_refresh_every,
            refine_top=col.refine_top, refine_steps=col.refine_steps,
            seed=stage_seed(seed, "mvr"), checkpoint_path=work / "mvr_checkpoint.pt", resume=True,
            progress=config.progress,
        )
        model = collector.run()
        if device.type != "cpu":
            model = model.cpu()  # a device-free artefact: loads on any machine
        save_atomic(model.state_dict(), out / "model.pt")
        save_atomic(collector.transitions.to_dict(), out / "transitions.pt")
        trace = [float(v) for v in collector.max_sigma_trace]
        # the collector's count includes the queries a resumed run restored from its checkpoint (the
        # simulator of this process counts only those made since)
        mvr_queries = int(collector.num_queries)
        return {"queries": fit_queries + mvr_queries, "fit_queries": fit_queries, "mvr_queries": mvr_queries,
                "max_sigma_first": trace[0], "max_sigma_last": trace[-1], **hp_info}

    return run


def load_gp_model(path: Path | str, env_cfg: EnvLike, device: str | torch.device = "cpu",
                  mean_kernel: str = "tiled") -> GPDynamicsModel:
    """Rebuilds the GP world model f_hat_n saved by :func:`mvr_stage` (identical predictions).

    The artefact is read with ``map_location="cpu"`` whatever device computed it.

    Args:
        path: the ``mvr`` artefact directory.
        env_cfg: the ``env`` config of the run.
        device: where the rebuilt model goes (its inputs must then live there too).
        mean_kernel: how the model evaluates its mean (``model.mean_kernel``: ``tiled`` or
            ``native``, see :class:`~torchrl_dr.models.GPDynamicsModel`).

    Returns:
        The ``GPDynamicsModel`` (on ``device``).

    Raises:
        ValueError: ``model.pt`` is missing, corrupt, unsafe or of another system (an entry of another
            shape or dtype than the model's).
    """
    from torchrl_dr.models import GPDynamicsModel

    sim = build_simulator(env_cfg)
    model = GPDynamicsModel.from_simulator(sim, hyperparams=sim.name)
    file = Path(path) / "model.pt"
    model.load_state_dict(check_state_dict(load_tensors(file, "GP model artefact"), model, file, "GP model artefact"))
    model.mean_kernel = mean_kernel
    return model if torch.device(device).type == "cpu" else model.to(device)


def mean_kernel_of(cfg: Any) -> str:
    """The run's ``model.mean_kernel`` (``tiled`` for configs saved before it existed)."""
    model = cfg.get("model") if hasattr(cfg, "get") else None
    return str(model.get("mean_kernel", "tiled")) if model is not None else "tiled"


def make_model_env(model: Any, sim: Simulator, mode: str, seed: int, num_samples: int = 0,
                   include_model_std: bool = False, project_to_state_box: bool = True,
                   model_std_scale: float = 1.0) -> EnvBase:
    """The learned environment (``GPModelEnv``) on f_hat_n with P^o's reward, horizon, s_0 law.

    Args:
        model: the GP world model.
        sim: supplies reward, horizon, initial states and action box (never queried).
        mode: ``mean`` (s' = mu_n) or ``sample`` (s' ~ P_f_hat(s, a)).
        seed: seed of the env's generator.
        num_samples: K next-state samples per step from P_f_hat(s, a) (0 = none).
        include_model_std: add sigma_n^2 to the sampling variance of P_f_hat.
        model_std_scale: beta, the variance then being sigma^2 + beta^2 sigma_n^2.
        project_to_state_box: project predicted next states onto the state space S (the box
            ``sim.state_bounds``), see :class:`~torchrl_dr.envs.GPModelEnv`.

    Returns:
        The ``GPModelEnv``, on the model's device (the simulator's reward is evaluated on tensors
        of that device; the env's generator stays on the CPU, so every device draws the same
        initial states and noise).
    """
    from torchrl_dr.envs import GPModelEnv

    return GPModelEnv(model, sim, mode=mode, seed=seed, num_samples=int(num_samples),
                      include_model_std=include_model_std, model_std_scale=float(model_std_scale),
                      project_to_state_box=project_to_state_box)


def learned_env(ctx: RunContext, mvr: ArtefactRef, mode: str = "mean", tag: str = "env", num_samples: int = 0,
                on: str = "cpu") -> tuple[EnvBase, Simulator]:
    """The learned env on the run's f_hat_n, with a fresh simulator (never queried: its counter stays 0).

    Args:
        ctx: the run.
        mvr: the MVR artefact (the GP is read from it when this is called).
        mode: ``mean`` or ``sample`` (see :func:`make_model_env`).
        tag: names the env's seed, ``stage_seed(seed, "model_env", tag)``.
        num_samples: K next-state samples per step.
        on: the device the GP (and so the env) steps on.

    Returns:
        ``(env, sim)``.
    """
    cfg = ctx.cfg
    model = load_gp_model(mvr.path, ctx.env_cfg, on, mean_kernel_of(cfg))
    sim = build_simulator(ctx.env_cfg)
    env = make_model_env(model, sim, mode, stage_seed(ctx.seed, "model_env", tag), num_samples,
                         bool(cfg.behavior.dataset.include_model_std), bool(cfg.model.project_to_state_box),
                         float(cfg.behavior.dataset.model_std_scale))
    return env, sim


def mvr_plans(ctx: RunContext, resolved: Mapping[str, ArtefactRef]) -> list[StagePlan]:
    """The run's ``mvr`` stage: f_hat_n from ``collector.budget`` MVR queries (no upstream).

    Args:
        ctx: the run.
        resolved: the artefacts of earlier stages (none needed).

    Returns:
        One plan, named ``mvr``.
    """
    cfg = ctx.cfg
    key = keys.mvr_stage_key(ctx.env_cfg, ctx.seed, plain(cfg.model), plain(cfg.collector), ctx.on_dev)
    return [StagePlan("mvr", key, {}, mvr_stage(MVRStageConfig.from_config(cfg)))]
