"""Schema of the ``behavior`` group (SAC, CEM MPC and the offline dataset D) and its checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, List

from torchrl_dr.modules.mpc import CEM_DEFAULTS
from torchrl_dr.pipeline.config.checks import at_least, choice, in_range, positive
from torchrl_dr.trainers.sac import SAC_DEFAULTS, UPDATE_IMPLS

__all__ = ["SACConfig", "MPCConfig", "DatasetConfig", "BehaviorConfig", "validate_behavior_choices",
           "validate_behavior_sizes"]


@dataclass
class SACConfig:
    """Soft Actor-Critic (TorchRL ``SACLoss``) used as behaviour policy and baseline.

    Defaults follow rl-baselines3-zoo's Pendulum-v1 SAC (lr 1e-3, batch 256, 256-256 MLPs,
    tau 0.005, gamma 0.99, one update per environment step).

    Attributes:
        model_steps: environment steps of SAC trained on the learned model f_hat_n.
        true_steps: environment steps of the SAC baseline on the true simulator (each a query).
        init_random_steps: uniformly random steps before learning starts.
        frames_per_batch: environment steps collected between blocks of updates.
        utd_ratio: gradient updates per environment step.
        batch_size: minibatch size of the updates.
        buffer_size: replay-buffer capacity.
        lr: Adam learning rate of actor, critics and temperature.
        hidden: hidden layer widths of actor and critics.
        gamma: discount gamma.
        tau: Polyak coefficient of the target critics.
        checkpoint_every: environment steps between resumable checkpoints (kept in the stage's
            work directory until it finishes; not part of the artefact's key).
        num_envs: environments stepped in parallel (a batched tensor env).
        update_impl: ``sacloss`` (TorchRL's ``SACLoss``, the default: the published rows) or
            ``lean`` (the same maths as plain tensor code, ``StackedSAC`` with one run: 1.6–2x the
            updates/s here, and the random streams of the stacked SAC of ``stack=[seed]``
            sweeps; CPU only). Left out of the SAC artefact key at ``sacloss``.
    """

    model_steps: int = 20000
    true_steps: int = 10000
    init_random_steps: int = SAC_DEFAULTS.init_random_steps
    frames_per_batch: int = SAC_DEFAULTS.frames_per_batch
    utd_ratio: float = SAC_DEFAULTS.utd_ratio
    batch_size: int = SAC_DEFAULTS.batch_size
    buffer_size: int = SAC_DEFAULTS.buffer_size
    lr: float = SAC_DEFAULTS.lr
    hidden: List[int] = field(default_factory=lambda: list(SAC_DEFAULTS.hidden))
    gamma: float = SAC_DEFAULTS.gamma
    tau: float = SAC_DEFAULTS.tau
    checkpoint_every: int = SAC_DEFAULTS.checkpoint_every
    num_envs: int = SAC_DEFAULTS.num_envs
    update_impl: str = UPDATE_IMPLS[0]


@dataclass
class MPCConfig:
    """CEM model-predictive control (TorchRL ``CEMPlanner``), replanning every step.

    Defaults: the iCEM settings the paper reused for Cartpole (30 samples, horizon 15,
    6 elites, 5 iterations: 30 * 5 * 15 = 2250 model queries per step).

    Attributes:
        num_candidates: action sequences sampled per CEM iteration.
        planning_horizon: length of each sequence (steps).
        top_k: elites the sampling distribution is refitted to.
        optim_steps: CEM iterations per step.
    """

    num_candidates: int = CEM_DEFAULTS.num_candidates
    planning_horizon: int = CEM_DEFAULTS.horizon
    top_k: int = CEM_DEFAULTS.top_k
    optim_steps: int = CEM_DEFAULTS.iterations


@dataclass
class DatasetConfig:
    """Offline dataset D generated with the epsilon-greedy behaviour policy.

    Attributes:
        num_transitions: |D| (10^6 in the paper).
        num_envs: episodes rolled out in parallel (batched tensors).
        model_mode: ``mean`` (f_hat_n = mu_n) or ``sample`` (s' ~ P_f_hat(s, a) = N(mu_n, sigma^2 I))
            for the next state stored from the learned model.
        include_model_std: add the GP posterior variance sigma_n^2(s, a) to the variance of
            P_f_hat (for ``sample`` mode and the K next-state samples); default: sigma = the GP's
            noise std only.
        model_std_scale: beta of that epistemic spread, variance sigma^2 + beta^2 sigma_n^2
            (``include_model_std`` only; default 1). Left out of the dataset's artefact key at 1.
    """

    num_transitions: int = 1000000
    num_envs: int = 1000
    model_mode: str = "mean"
    include_model_std: bool = False
    model_std_scale: float = 1.0


@dataclass
class BehaviorConfig:
    """The non-robust behaviour policy (on the learned model) and online baseline (on P^o).

    Attributes:
        kind: ``sac`` (Pendulum, Reacher) or ``mpc`` (Cartpole).
        sac: SAC settings.
        mpc: CEM MPC settings.
        dataset: offline-dataset generation settings.
    """

    kind: str = "sac"
    sac: SACConfig = field(default_factory=SACConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)


def validate_behavior_choices(cfg: Any) -> None:
    """The behaviour kind, the dataset's model mode and its epistemic scale, SAC's update implementation."""
    choice("behavior.kind", cfg.behavior.kind)
    choice("behavior.dataset.model_mode", cfg.behavior.dataset.model_mode)
    choice("behavior.sac.update_impl", cfg.behavior.sac.update_impl)
    if cfg.behavior.sac.update_impl == "lean" and "device" in cfg and str(cfg.device) != "cpu":
        raise ValueError(f"behavior.sac.update_impl='lean' runs on the CPU only, got device={cfg.device!r}; "
                         "use update_impl=sacloss")
    beta = cfg.behavior.dataset.model_std_scale
    if not (math.isfinite(beta) and beta >= 0.0):
        raise ValueError(f"behavior.dataset.model_std_scale={beta!r} must be finite and >= 0")
    if beta != 1.0 and not cfg.behavior.dataset.include_model_std:
        raise ValueError(f"behavior.dataset.model_std_scale={beta!r} scales sigma_n, which only enters with "
                         "behavior.dataset.include_model_std=true")


def validate_behavior_sizes(cfg: Any) -> None:
    """The dataset's sizes, SAC's step counts, rates and widths, and (``kind: mpc``) CEM's counts."""
    ds = cfg.behavior.dataset
    at_least("behavior.dataset.num_transitions", ds.num_transitions, 1)
    at_least("behavior.dataset.num_envs", ds.num_envs, 1)
    sac = cfg.behavior.sac
    for name in ("model_steps", "true_steps", "batch_size", "frames_per_batch", "num_envs", "checkpoint_every",
                 "buffer_size"):
        at_least(f"behavior.sac.{name}", getattr(sac, name), 1)
    at_least("behavior.sac.init_random_steps", sac.init_random_steps, 0)
    positive("behavior.sac.utd_ratio", sac.utd_ratio)
    positive("behavior.sac.lr", sac.lr)
    in_range("behavior.sac.gamma", sac.gamma, 0.0, 1.0, True, True)
    in_range("behavior.sac.tau", sac.tau, 0.0, 1.0, True, False)
    if len(sac.hidden) == 0 or not all(int(h) >= 1 for h in sac.hidden):
        raise ValueError(f"behavior.sac.hidden={list(sac.hidden)!r} must be a non-empty list of layer widths >= 1")
    if cfg.behavior.kind == "mpc":
        mpc = cfg.behavior.mpc
        for name in ("num_candidates", "planning_horizon", "optim_steps"):
            at_least(f"behavior.mpc.{name}", getattr(mpc, name), 1)
        if not 1 <= mpc.top_k <= mpc.num_candidates:
            raise ValueError(
                f"behavior.mpc.top_k={mpc.top_k!r} must lie in [1, behavior.mpc.num_candidates={mpc.num_candidates}]"
            )
