"""Stage: train MVR+RFQI / MVR+FQI / RFQI / FQI on an offline dataset, and load the policy back.

RFQI (``robust=True``) uses :class:`torchrl_dr.objectives.RFQILoss` with the method's divergence
and radius rho; ``k_samples > 0`` selects the K-sample target inf_{p in P(s, a)} E_p[V(s')] on the
K next-state samples stored with the data, ``k_samples = 0`` the single-sample TV target
(``tv_target``: closed form, or the dual at a network eta(s, a), clamped or not) with the floor
``tv_floor``. FQI uses :class:`torchrl_dr.objectives.FQILoss`; with ``k_samples > 0`` it is the
K-sample control: the nominal mean over the same K atoms. Rewards are mapped to [0, 1] with the
simulator's ``reward_bounds`` inside the losses; with ``algo.angle_features`` the networks see the
simulator's angles as (cos, sin).

Artefacts written before these settings existed hold no such keys; they are rebuilt with the
behaviour of that time (dual target, batch floor, raw angles, Polyak tau). :func:`build_loss`
therefore reads the plain ``method.json`` record (a mapping), while the stage itself reads its
typed :class:`OfflineStageConfig`.

Device: the loss, its trainer's updates and the rebuilt policy run on ``device``; the dataset
stays memory-mapped on the CPU and each minibatch is copied to the device.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn
from torchrl.record.loggers import Logger

from torchrl_dr.checkpointing import load_tensors, save_atomic
from torchrl_dr.config import METHOD_LABELS, PLANNER_LABELS, AlgoConfig, EnvConfig, MethodConfig
from torchrl_dr.data import load_dataset
from torchrl_dr.pipeline.stages.common import EnvLike, StageFn, as_record, build_simulator

__all__ = ["OfflineStageConfig", "algo_record", "build_loss", "offline_stage", "load_offline_policy"]

#: default number of candidate actions the BCQ evaluation policy decodes per state
#: (``eval.policy_samples``; the released RFQI ``select_action`` decodes 100).
POLICY_SAMPLES = 10


def algo_record(algo: AlgoConfig) -> dict[str, Any]:
    """The ``algo`` settings every offline method shares (no per-method entry), as a plain dict.

    This is what an ``offline_<method>`` artefact records in ``method.json`` and its key holds.

    Args:
        algo: the typed ``algo`` config.

    Returns:
        ``dataclasses.asdict(algo)`` without the method and planner entries.
    """
    return {k: v for k, v in as_record(algo).items() if k not in METHOD_LABELS and k not in PLANNER_LABELS}


@dataclass(frozen=True)
class OfflineStageConfig:
    """Settings of one offline method's stage.

    Attributes:
        method: the method's settings (``algo.<method>``: steps, batch size, robust set, ...).
        algo: the shared ``algo`` settings (gamma, lr, tau, target updates, logging, checkpoints).
        env: the ``env`` config (dimensions and boxes of the simulator).
        seed: seed of the loss's and the trainer's generators and of torch's global generator.
        device: where the loss and its updates run.
        progress: show the trainer's progress bar.
    """

    method: MethodConfig
    algo: AlgoConfig
    env: EnvConfig
    seed: int
    device: str = "cpu"
    progress: bool = False

    @classmethod
    def from_config(cls, cfg: DictConfig, name: str, seed: int) -> "OfflineStageConfig":
        """The settings of method ``name`` (``algo.<name>``) from the root config, with the stage's ``seed``."""
        return cls(method=OmegaConf.to_object(cfg.algo[name]), algo=OmegaConf.to_object(cfg.algo),
                   env=OmegaConf.to_object(cfg.env), seed=int(seed), device=str(cfg.device),
                   progress=bool(cfg.progress))


MethodLike = Union[MethodConfig, Mapping[str, Any]]


def build_loss(method: MethodLike, algo: Union[AlgoConfig, Mapping[str, Any]], env_cfg: EnvLike,
               seed: int) -> nn.Module:
    """The FQI / RFQI loss module of one method.

    It reads plain records (``method.json`` of artefacts of every version, with ``.get``
    defaults for keys older artefacts lack); typed configs are turned into such records first.

    Args:
        method: the ``algo.<method>`` config (robust, rho, divergence, k_samples, tv_target,
            tv_floor, tv_floor_quantile, tv_floor_states, tv_floor_every,
            num_target_actions_per_sample).
        algo: shared settings (gamma, angle_features, loss_kwargs).
        env_cfg: the ``env`` config (dimensions and boxes of the simulator).
        seed: seed of the loss's generator.

    Returns:
        ``FQILoss`` or ``RFQILoss`` with its value estimator set to gamma.
    """
    from torchrl_dr.objectives import FQILoss, RFQILoss

    method = as_record(method)
    algo = algo_record(algo) if isinstance(algo, AlgoConfig) else dict(algo)
    sim = build_simulator(env_cfg)
    kwargs = dict(
        action_bounds=sim.action_bounds, observation_bounds=sim.state_bounds, reward_bounds=sim.reward_bounds,
        gamma=float(algo["gamma"]), seed=int(seed), **dict(algo.get("loss_kwargs", {})),
    )
    # .get defaults: the behaviour of artefacts trained before these keys existed
    if algo.get("angle_features", False):
        kwargs["angle_dims"] = tuple(sim.angle_dims)
    if method.get("num_target_actions_per_sample") is not None:
        kwargs["num_target_actions_per_sample"] = int(method["num_target_actions_per_sample"])
    mode = "k_samples" if int(method["k_samples"]) > 0 else "single"
    if method["robust"]:
        tv = dict(tv_target=method.get("tv_target", "dual"), tv_floor=method.get("tv_floor", "batch"),
                  floor_quantile=float(method.get("tv_floor_quantile", 0.0)),
                  floor_states=int(method.get("tv_floor_states", 1024)),
                  floor_every=int(method.get("tv_floor_every", 100)))
        loss = RFQILoss(sim.state_dim, sim.action_dim, divergence=method["divergence"], rho=float(method["rho"]),
                        sample_mode=mode, **tv, **kwargs)
    else:
        loss = FQILoss(sim.state_dim, sim.action_dim, sample_mode=mode, **kwargs)
    loss.make_value_estimator(gamma=float(algo["gamma"]))
    return loss


def offline_stage(dataset_path: Path, config: OfflineStageConfig,
                  logger_factory: Callable[[Path], Logger | None] | None = None) -> StageFn:
    """Stage function: trains one method on the dataset at ``dataset_path``; writes ``loss.pt``.

    Training runs in :class:`torchrl_dr.trainers.OfflineTrainer` (fused Adam, ``SoftUpdate`` or
    ``HardUpdate`` of the target networks, checkpoints in the stage's work directory so an
    interrupted run resumes where it stopped).

    Args:
        dataset_path: the ``dataset_*`` artefact directory.
        config: the stage's settings.
        logger_factory: ``artefact_dir -> Logger`` (see :func:`torchrl_dr.loggers.make_logger`);
            default: TorchRL ``CSVLogger`` logs in the artefact (``logs/train/scalars/``).

    Returns:
        The stage function; ``meta`` holds ``queries`` (0), ``updates``, ``update_s`` and the
        last logged metrics (``final``).
    """
    method, algo, seed = config.method, config.algo, config.seed
    method_rec, algo_rec, env_rec = as_record(method), algo_record(algo), as_record(config.env)

    def run(out: Path, work: Path) -> dict[str, Any]:
        from torchrl_dr.trainers import OfflineTrainer

        torch.manual_seed(seed)
        rb = load_dataset(dataset_path)
        loss = build_loss(method_rec, algo_rec, env_rec, seed)
        logger = logger_factory(out) if logger_factory is not None else None
        device = torch.device(config.device)
        trainer = OfflineTrainer(
            loss, rb, total_updates=method.steps, batch_size=method.batch_size, lr=algo.lr,
            tau=algo.tau, target_update=algo.target_update, target_update_period=algo.target_update_period,
            adam_impl="fused", logger=logger, log_dir=out / "logs" if logger_factory is None else None,
            exp_name="train", log_every=algo.log_every, checkpoint_dir=work, checkpoint_every=algo.checkpoint_every,
            resume=True, progress_bar=config.progress, seed=seed, device=None if device.type == "cpu" else device,
        )
        t0 = time.perf_counter()
        final = trainer.train()
        update_s = time.perf_counter() - t0
        save_atomic(loss.state_dict(), out / "loss.pt")
        (out / "method.json").write_text(json.dumps(
            {"method": method_rec, "algo": algo_rec, "env": env_rec, "seed": seed}, default=str))
        return {"queries": 0, "updates": trainer.updates, "update_s": update_s,
                "final": {k: float(v) for k, v in (final or {}).items()}}

    return run


def load_offline_policy(path: Path, env_cfg: EnvLike, num_samples: int = POLICY_SAMPLES,
                        device: str | torch.device = "cpu") -> nn.Module:
    """Rebuilds a trained method's BCQ policy (``observation`` -> ``action``) from its artefact.

    Args:
        path: the ``offline_<method>`` artefact directory.
        env_cfg: the ``env`` config.
        num_samples: candidate actions decoded, perturbed and ranked by Q_1 per state.
        device: where the networks (and the policy's latent generator) live; the policy then
            reads observations on that device (wrap it with :func:`torchrl_dr.modules.on_device`
            for CPU callers).

    Returns:
        The policy (``TensorDictModule``).

    Raises:
        ValueError: ``loss.pt`` is missing, corrupt or unsafe.
    """
    spec = json.loads((Path(path) / "method.json").read_text())
    loss = build_loss(spec["method"], spec["algo"], env_cfg, int(spec["seed"]))
    loss.load_state_dict(load_tensors(Path(path) / "loss.pt", "offline method artefact"))
    if torch.device(device).type != "cpu":
        loss.to(device)
    return loss.policy(num_samples=int(num_samples), seed=int(spec["seed"]))
