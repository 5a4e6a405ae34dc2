"""The dataset stage: |D| epsilon-greedy transitions of a behaviour policy, memory-mapped.

The env is the learned model (MVR+ methods) or P^o (RFQI / FQI: every transition, and every
planning rollout of an MPC behaviour policy on P^o, is a counted query). With a K-sample robust
loss downstream, the learned env also writes K next-state samples per transition.

Device: the rollout runs on the CPU envs; a SAC behaviour policy on another device acts through
:func:`torchrl_dr.modules.on_device` (the policy factory's job), the epsilon-greedy rule's coin
flips and uniform actions come from its CPU generator either way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from torchrl_dr.pipeline.config import DatasetConfig
from torchrl_dr.data import generate_dataset
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.modules import EpsilonGreedy
from torchrl_dr.pipeline import keys
from torchrl_dr.pipeline.stages.behaviour import behaviour_hash, behaviour_policy
from torchrl_dr.pipeline.stages.common import StageFn, projected_fraction, stage_seed
from torchrl_dr.pipeline.stages.mvr import learned_env
from torchrl_dr.pipeline.stages.plan import ArtefactRef, RunContext, StagePlan, plain

__all__ = ["DatasetStageConfig", "dataset_stage", "dataset_plans", "dataset_name"]


@dataclass(frozen=True)
class DatasetStageConfig:
    """Settings of one dataset stage.

    Attributes:
        dataset: size, parallel episodes and model mode of D (``behavior.dataset``).
        epsilon: random-action probability of the epsilon-greedy rule.
        k_samples: K next-state samples stored per transition (0 = none; the env writes them).
        seed: seed of the epsilon-greedy generator and of torch's global generator.
        progress: send progress lines to the stage's ``log``.
    """

    dataset: DatasetConfig
    epsilon: float
    k_samples: int
    seed: int
    progress: bool = False

    @classmethod
    def from_config(cls, cfg: DictConfig, epsilon: float, k_samples: int, seed: int) -> "DatasetStageConfig":
        """The stage's settings from the root config and what the enabled methods need."""
        return cls(dataset=OmegaConf.to_object(cfg.behavior.dataset), epsilon=float(epsilon),
                   k_samples=int(k_samples), seed=int(seed), progress=bool(cfg.progress))


def dataset_stage(
    env_factory: Callable[[], tuple[EnvBase, Simulator]],
    policy_factory: Callable[[EnvBase, Simulator], Callable[[TensorDictBase], TensorDictBase]],
    config: DatasetStageConfig,
    log: Callable[[str], None] | None = None,
) -> StageFn:
    """Stage: ``dataset.num_transitions`` epsilon-greedy transitions on an env, memory-mapped.

    Args:
        env_factory: returns ``(env, true_sim)``.
        policy_factory: ``(env, true_sim) -> policy``: the greedy behaviour policy.
        config: the stage's settings.
        log: progress callable (used when ``config.progress``).

    Returns:
        The stage function; ``meta`` holds ``queries``, ``epsilon``, ``projected_fraction`` and
        :func:`~torchrl_dr.data.generate_dataset`'s info (transitions, mean_reward, k_samples).
    """

    def run(out: Path, work: Path) -> dict[str, Any]:
        torch.manual_seed(config.seed)
        env, true_sim = env_factory()
        before = true_sim.num_queries
        base = policy_factory(env, true_sim)
        low, high = true_sim.action_bounds
        policy = EpsilonGreedy(base, low, high, config.epsilon, torch.Generator().manual_seed(config.seed))
        info = generate_dataset(env, policy, config.dataset.num_transitions, out,
                                num_envs=config.dataset.num_envs, k_samples=config.k_samples,
                                progress=log if config.progress else None)
        return {"queries": true_sim.num_queries - before, "epsilon": config.epsilon,
                "projected_fraction": projected_fraction(env), **info}

    return run


def dataset_name(source: str, epsilon: float) -> str:
    """The plan name of the dataset of ``source`` (``model`` or ``simulator``) at ``epsilon``."""
    return f"dataset_{source}@{float(epsilon)!r}"


def dataset_plans(ctx: RunContext, resolved: Mapping[str, ArtefactRef]) -> list[StagePlan]:
    """The run's ``dataset_<source>`` stages: one per (source, epsilon) the enabled methods train on,
    with the largest K any of them needs.

    Args:
        ctx: the run.
        resolved: the artefacts of earlier stages (``mvr``; ``behavior_model`` / ``baseline_true``
            for a SAC behaviour policy).

    Returns:
        The plans, by (source, epsilon), named by :func:`dataset_name`.
    """
    cfg, seed, mvr = ctx.cfg, ctx.seed, resolved["mvr"]
    dataset_cfg = plain(cfg.behavior.dataset)
    needs: dict[tuple[str, float], int] = {}
    for m in ctx.enabled.values():
        need = (m.data, float(m.epsilon))
        needs[need] = max(needs.get(need, 0), int(m.k_samples))
    plans = []
    for (source, eps), k in sorted(needs.items()):
        model = source == "model"
        behaviour = resolved.get("behavior_model" if model else "baseline_true")  # None: CEM MPC
        key = keys.dataset_stage_key(source, eps, k, dataset_cfg, behaviour_hash(ctx, behaviour),
                                     mvr.key_hash if model else None, ctx.env_cfg, seed)
        upstream = {**({"behavior": behaviour} if behaviour is not None else {}), **({"upstream": mvr} if model else {})}
        env_factory = (lambda k=k: learned_env(ctx, mvr, cfg.behavior.dataset.model_mode, "data", k)) if model else (
            lambda: ctx.true_env("data"))
        config = DatasetStageConfig.from_config(cfg, eps, k, stage_seed(seed, "dataset", source, eps))
        run = dataset_stage(env_factory, behaviour_policy(ctx, "model" if model else "true", behaviour), config, ctx.log)
        plans.append(StagePlan(f"dataset_{source}", key, upstream, run, name=dataset_name(source, eps)))
    return plans
