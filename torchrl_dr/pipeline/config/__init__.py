"""Structured configuration of the experiment pipeline (hydra / OmegaConf schema), one module per domain.

Each dataclass is the schema of one hydra config group under ``torchrl_dr/conf/``; :class:`Config`
(:mod:`.root`) is the root. The modules follow TorchRL's ``trainers/algorithms/configs/``: one per
domain, each holding its dataclasses and the checks of their keys:

* :mod:`.env` (``env``), :mod:`.model` (``model``), :mod:`.collector` (``collector``);
* :mod:`.behavior` (``behavior``: SAC, CEM MPC, the offline dataset);
* :mod:`.methods` (``algo.<offline method>``), :mod:`.planner` (``algo.mvr_rfvi`` / ``mvr_fvi``: CEM,
  actor-critic), :mod:`.algo` (``algo``);
* :mod:`.eval` (``eval``), :mod:`.logger` (``logger``), :mod:`.root` (the root and :func:`validate`);
* :mod:`.checks`: the method labels, the valid choices (the library's own tuples) and range checks.

The schemas are registered in hydra's ``ConfigStore`` by :func:`register_configs` (called by
:mod:`torchrl_dr.conf`), so an unknown key or a value of the wrong type fails with hydra's message
before any stage runs. Nothing here imports hydra at import time: library code stays usable without
it (``OmegaConf.structured(Config)`` builds the same schema). :mod:`torchrl_dr.config` re-exports
these names (and the artefact-key records, now in :mod:`torchrl_dr.pipeline.keys`).

Glossary (config name -> paper symbol):
    collector.budget: n, the number of MVR queries of the true simulator (60 / 150 / 2000).
    behavior.dataset.num_transitions: size of the offline dataset D (10^6 in the paper).
    algo.<method>.epsilon: random-action probability of the epsilon-greedy data rule (0.3 / 0.5).
    algo.<method>.rho: radius rho of the uncertainty set P(s, a).
    algo.<method>.divergence: the uncertainty set's divergence (``tv``, ``kl``, ``chi2``).
    algo.<method>.k_samples: K next-state samples per (s, a) for the K-sample robust target
        (0: single-sample RFQI with a dual network eta(s, a)).
    algo.gamma: discount factor gamma.
    eval.episodes: episodes per perturbation value (20 in the paper).
"""

from __future__ import annotations

from torchrl_dr.pipeline.config.algo import AlgoConfig, validate_offline_targets
from torchrl_dr.pipeline.config.behavior import BehaviorConfig, DatasetConfig, MPCConfig, SACConfig
from torchrl_dr.pipeline.config.checks import (METHOD_LABELS, PLANNER_LABELS, RHO_RANGES, SINGLE_SAMPLE_DIVERGENCES,
                                              VALID_CHOICES, ZERO_ACTION_LABEL)
from torchrl_dr.pipeline.config.collector import CollectorConfig
from torchrl_dr.pipeline.config.env import EnvConfig
from torchrl_dr.pipeline.config.eval import (RANDOM_ACTION_KNOB, EvalConfig, PerturbationConfig, eval_protocol,
                                            perturbation_configs)
from torchrl_dr.pipeline.config.logger import LoggerConfig
from torchrl_dr.pipeline.config.methods import MethodConfig
from torchrl_dr.pipeline.config.model import ModelConfig
from torchrl_dr.pipeline.config.planner import ActorCriticConfig, CEMConfig, PlannerConfig
from torchrl_dr.pipeline.config.root import (DEFAULT_STACK_STAGES, DEVICE_TYPES, FORMER_STACK_STAGES, RENAMED_ROOT_KEYS,
                                            STACK_STAGES, STACKABLE_KEYS, Config, register_check, rename_old_root_keys,
                                            validate, validate_device, validate_stack, validate_stack_stages)

__all__ = [
    "EnvConfig",
    "ModelConfig",
    "CollectorConfig",
    "SACConfig",
    "MPCConfig",
    "DatasetConfig",
    "BehaviorConfig",
    "MethodConfig",
    "CEMConfig",
    "ActorCriticConfig",
    "PlannerConfig",
    "AlgoConfig",
    "PerturbationConfig",
    "EvalConfig",
    "LoggerConfig",
    "Config",
    "register_configs",
    "register_check",
    "validate",
    "validate_device",
    "validate_stack",
    "validate_stack_stages",
    "rename_old_root_keys",
    "validate_offline_targets",
    "perturbation_configs",
    "eval_protocol",
    "METHOD_LABELS",
    "PLANNER_LABELS",
    "ZERO_ACTION_LABEL",
    "STACKABLE_KEYS",
    "STACK_STAGES",
    "DEFAULT_STACK_STAGES",
    "FORMER_STACK_STAGES",
    "RENAMED_ROOT_KEYS",
    "VALID_CHOICES",
    "RHO_RANGES",
    "SINGLE_SAMPLE_DIVERGENCES",
    "RANDOM_ACTION_KNOB",
    "DEVICE_TYPES",
]


def register_configs() -> None:
    """Registers the schemas in hydra's ``ConfigStore``.

    The root schema is stored as ``base_config`` (the first entry of ``torchrl_dr/conf/config.yaml``'s
    defaults list) and each group schema as ``<group>/base_<group>`` so group yaml files can
    extend it.
    """
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    for group, node in (
        ("env", EnvConfig),
        ("model", ModelConfig),
        ("collector", CollectorConfig),
        ("behavior", BehaviorConfig),
        ("algo", AlgoConfig),
        ("eval", EvalConfig),
        ("logger", LoggerConfig),
    ):
        cs.store(group=group, name=f"base_{group}", node=node)
    # the default sweeper of config.yaml, ``hydra/sweeper/stacked``, is stored by the sweeper's
    # side: torchrl_dr.sweeps.register_sweeper_config (called by torchrl_dr.conf and the plugin)
