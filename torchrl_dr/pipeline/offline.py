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
behaviour of that time (dual target, batch floor, raw angles, Polyak tau).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torchrl.record.loggers import Logger

from torchrl_dr.checkpointing import load_tensors, save_atomic
from torchrl_dr.data import load_dataset

__all__ = ["build_loss", "offline_stage", "load_offline_policy"]

#: default number of candidate actions the BCQ evaluation policy decodes per state
#: (``eval.policy_samples``; the released RFQI ``select_action`` decodes 100).
POLICY_SAMPLES = 10


def build_loss(method: Mapping[str, Any], algo: Mapping[str, Any], env_cfg: Mapping[str, Any], seed: int) -> nn.Module:
    """The FQI / RFQI loss module of one method.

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
    from torchrl_dr.pipeline.stages import build_simulator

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


def offline_stage(dataset_path: Path, method: Mapping[str, Any], algo: Mapping[str, Any], env_cfg: Mapping[str, Any],
                  seed: int, progress: bool, logger_factory: Callable[[Path], Logger | None] | None = None):
    """Stage function: trains one method on the dataset at ``dataset_path``; writes ``loss.pt``.

    Training runs in :class:`torchrl_dr.trainers.OfflineTrainer` (fused Adam, ``SoftUpdate`` or
    ``HardUpdate`` of the target networks, checkpoints in the stage's work directory so an
    interrupted run resumes where it stopped).

    Args:
        logger_factory: ``artefact_dir -> Logger`` (see :func:`torchrl_dr.loggers.make_logger`);
            default: TorchRL ``CSVLogger`` logs in the artefact (``logs/train/scalars/``).
    """

    def run(out: Path, work: Path) -> dict[str, Any]:
        from torchrl_dr.trainers import OfflineTrainer

        torch.manual_seed(seed)
        rb = load_dataset(dataset_path)
        loss = build_loss(method, algo, env_cfg, seed)
        logger = logger_factory(out) if logger_factory is not None else None
        trainer = OfflineTrainer(
            loss, rb, total_updates=int(method["steps"]), batch_size=int(method["batch_size"]), lr=float(algo["lr"]),
            tau=float(algo["tau"]), target_update=str(algo.get("target_update", "soft")),
            target_update_period=int(algo.get("target_update_period", 200)), adam_impl="fused", logger=logger,
            log_dir=out / "logs" if logger_factory is None else None, exp_name="train",
            log_every=int(algo["log_every"]), checkpoint_dir=work, checkpoint_every=int(algo["checkpoint_every"]),
            resume=True, progress_bar=progress, seed=seed,
        )
        t0 = time.perf_counter()
        final = trainer.train()
        update_s = time.perf_counter() - t0
        save_atomic(loss.state_dict(), out / "loss.pt")
        (out / "method.json").write_text(json.dumps(
            {"method": dict(method), "algo": dict(algo), "env": dict(env_cfg), "seed": seed}, default=str))
        return {"queries": 0, "updates": trainer.updates, "update_s": update_s,
                "final": {k: float(v) for k, v in (final or {}).items()}}

    return run


def load_offline_policy(path: Path, env_cfg: Mapping[str, Any], num_samples: int = POLICY_SAMPLES) -> nn.Module:
    """Rebuilds a trained method's BCQ policy (``observation`` -> ``action``) from its artefact.

    Args:
        path: the ``offline_<method>`` artefact directory.
        env_cfg: the ``env`` config.
        num_samples: candidate actions decoded, perturbed and ranked by Q_1 per state.
    """
    spec = json.loads((Path(path) / "method.json").read_text())
    loss = build_loss(spec["method"], spec["algo"], env_cfg, int(spec["seed"]))
    loss.load_state_dict(load_tensors(Path(path) / "loss.pt", "offline method artefact"))
    return loss.policy(num_samples=int(num_samples), seed=int(spec["seed"]))
