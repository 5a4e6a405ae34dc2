"""The root schema :class:`Config` and :func:`validate`, which runs every group's checks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, List

from torchrl_dr.pipeline.config.algo import AlgoConfig, validate_algo_sizes, validate_offline_targets
from torchrl_dr.pipeline.config.behavior import BehaviorConfig, validate_behavior_choices, validate_behavior_sizes
from torchrl_dr.pipeline.config.checks import METHOD_LABELS, at_least, choice
from torchrl_dr.pipeline.config.collector import CollectorConfig, validate_collector_choices, validate_collector_sizes
from torchrl_dr.pipeline.config.env import EnvConfig, validate_env, validate_env_choices
from torchrl_dr.pipeline.config.eval import EvalConfig, validate_eval_methods, validate_eval_sizes, validate_perturbations
from torchrl_dr.pipeline.config.logger import LoggerConfig, validate_logger
from torchrl_dr.pipeline.config.methods import validate_method
from torchrl_dr.pipeline.config.model import ModelConfig, validate_model_choices, validate_model_sizes
from torchrl_dr.pipeline.config.planner import validate_planners

__all__ = ["Config", "validate", "register_check", "STACKABLE_KEYS", "validate_stack", "STACK_STAGES",
           "DEFAULT_STACK_STAGES", "FORMER_STACK_STAGES",
           "validate_stack_stages", "DEVICE_TYPES",
           "validate_device", "RENAMED_ROOT_KEYS", "rename_old_root_keys"]


#: the stages a stacked job (:func:`torchrl_dr.pipeline.runner.run_group`) can stack, as named in
#: ``stack_stages``: the behaviour SAC stages, the offline FQI / single-sample TV RFQI stages and the
#: planners' actor-critic route.
STACK_STAGES: tuple = ("sac", "offline", "planner")

#: the stages a stacked job stacks by default: those whose per-run throughput at S = 8 stacked runs
#: is at least 1.2x the single-run path's, measured side by side (benchmarks/bench_stacked.py at
#: Reacher sizes, benchmarks/results/bench_stacked_reacher_1thread.json: 1 thread, 2 cores under
#: a load of 6-8). S = 8 per run vs the single-run path: SAC 1.91x (29.0 against 15.2 updates/s
#: of ``SACLoss``; 1.38x the lean S = 1), stacked; the planners' actor-critic 1.08x (27.8 against
#: 25.8 updates/s of ``fit_planner``, lean), FQI 1.04x (2.13 against 2.05) and single-sample TV
#: RFQI 1.14x (1.00 against 0.87), not stacked: these run per run, under the sequential keys, with
#: the results of a run alone. The presets whose rows were made with stacked planners pin the
#: former list, :data:`FORMER_STACK_STAGES` (experiments/launch.py), so their keys stay the same.
DEFAULT_STACK_STAGES: tuple = ("sac",)

#: what a stacked job stacked before ``stack_stages`` existed: every stage it could
FORMER_STACK_STAGES: tuple = STACK_STAGES


@dataclass
class Config:
    """Root config of ``python -m torchrl_dr.run``.

    Attributes:
        name: experiment name (used in the run directory).
        seed: master seed; each stage derives its own seed from it and the stage name.
        artefact_dir: where stage artefacts live ("" = ``<run_dir>/artefacts``); point several
            runs of a sweep at one shared directory to compute shared stages (MVR, behaviour
            policy, datasets) once.
        num_threads: torch intra-op threads (0 = leave torch's default).
        device: torch device of the learned parts of every stage (``"cpu"``, ``"cuda"``,
            ``"cuda:1"``, ``"mps"``): the GP world model behind the learned env, SAC's
            networks and updates, the offline losses and their trainer, the planner's model and
            value fits, and the evaluated policies. The true simulators stay on the CPU (their
            states cross to and from the device at the env boundary). ``validate`` rejects an
            unavailable or malformed device before any work. ``"cpu"`` adds nothing to the
            artefact keys (CPU artefacts keep their hashes); another device is part of every
            stage's key (its artefacts differ numerically).
        progress: show progress bars.
        stack: keys of a ``-m`` sweep whose values may be trained together in one process
            (``stack=[seed]``, ``stack=[algo.rfqi.rho]``; allowed: :data:`STACKABLE_KEYS`).
            The sweeper of ``torchrl_dr.sweeps`` groups the jobs that differ only in these keys
            into one job; the stackable stages of the kinds ``stack_stages`` names (SAC:
            :func:`~torchrl_dr.trainers.sac_stacked.train_sac_stacked`; offline FQI / RFQI-TV:
            :class:`~torchrl_dr.trainers.offline_stacked.StackedOfflineTrainer`; actor-critic
            planners: :func:`~torchrl_dr.planners.build.fit_planners_stacked`) are stacked, every
            other stage runs per run, and each run writes its own directory. ``[]`` (default): one job
            per run. Outside a sweep it has no effect.
        stack_stages: which stages a stacked job stacks (allowed: :data:`STACK_STAGES`; default
            :data:`DEFAULT_STACK_STAGES`, chosen by measurement): ``sac`` (the behaviour SAC
            stages), ``offline`` (FQI / single-sample TV RFQI), ``planner`` (the planners'
            actor-critic route). A stage left out runs per run through the sequential path: its
            artefacts get the sequential keys (no ``stacked`` mark) and are those of a run alone
            (given the same upstream artefacts). Like ``stack``, it says how a sweep schedules
            its runs and is not written to a run's ``config.yaml``; outside a stacked job it has
            no effect.
        env, model, collector, behavior, algo, eval, logger: the config groups.
    """

    name: str = "default"
    seed: int = 0
    artefact_dir: str = ""
    num_threads: int = 0
    device: str = "cpu"
    progress: bool = True
    stack: List[str] = field(default_factory=list)
    stack_stages: List[str] = field(default_factory=lambda: list(DEFAULT_STACK_STAGES))
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def validate(cfg: Any) -> None:
    """Checks every choice, range and cross-key rule of ``cfg`` before any work starts.

    Called by :func:`torchrl_dr.pipeline.runner.run_pipeline` (and the hydra entry point) before
    a directory or an artefact is written, so a bad value fails within seconds rather than after
    hours of upstream stages. Beyond single-key ranges it checks:

    * per robust method, rho against its divergence (:data:`torchrl_dr.objectives.functional.RHO_RANGES`), and that single-sample
      RFQI (``k_samples = 0``) uses a divergence in :data:`SINGLE_SAMPLE_DIVERGENCES` (KL and
      chi2 need ``k_samples > 0``, which needs ``data = model``);
    * budgets and step counts >= 1, non-empty perturbation sweeps and value grids;
    * ``env.params``, each perturbation's knob(s) and ``fixed`` keys against the system's
      ``sim.params`` (plus ``random_action``), and every swept value giving a physical
      simulator (e.g. a relative length change p <= -1 is rejected);
    * ``eval.methods`` against the labels of the run, and that something is left to evaluate;
    * the checks higher layers add with :func:`register_check` (the offline stage,
      :mod:`torchrl_dr.pipeline.stages.offline`, adds ``algo.loss_kwargs`` against the loss
      constructors of the enabled methods);
    * ``device`` names a device torch can use here (:func:`validate_device`);
    * ``stack`` names keys of :data:`STACKABLE_KEYS` only (:func:`validate_stack`), and
      ``stack_stages`` stages of :data:`STACK_STAGES` only (:func:`validate_stack_stages`).

    Args:
        cfg: a composed :class:`Config` (DictConfig or dataclass instance).

    Raises:
        ValueError: naming the offending key, its value and what was expected.
    """
    from omegaconf import OmegaConf

    if not OmegaConf.is_config(cfg):  # a Config dataclass instance
        cfg = OmegaConf.structured(cfg)
    _validate_known_keys(cfg)
    validate_stack(cfg.stack if "stack" in cfg else [])
    validate_stack_stages(cfg.stack_stages if "stack_stages" in cfg else DEFAULT_STACK_STAGES)
    validate_device(cfg.device if "device" in cfg else "cpu")
    _validate_choices(cfg)
    _validate_budgets(cfg)
    for key in METHOD_LABELS:
        validate_method(f"algo.{key}", getattr(cfg.algo, key))
    validate_planners(cfg, choice, lambda key, value, allow_zero=False: at_least(key, value, 0 if allow_zero else 1))
    validate_env(cfg)
    validate_perturbations(cfg)
    validate_eval_methods(cfg)
    validate_offline_targets(cfg)
    for check in _REGISTERED_CHECKS:
        check(cfg)


#: checks added to :func:`validate` by the layers above the schema (:func:`register_check`), run
#: after the schema's own checks, in registration order.
_REGISTERED_CHECKS: List[Callable[[Any], None]] = []


def register_check(check: Callable[[Any], None]) -> None:
    """Adds ``check(cfg)`` to :func:`validate` (once; registering it again changes nothing).

    A check that needs code above the schema (building a loss, say) lives with that code and
    registers itself when its module is imported, so this module imports nothing above it.

    Args:
        check: called with the composed config (a DictConfig); raises ``ValueError`` naming the
            offending key, its value and what was expected.
    """
    if not callable(check):
        raise ValueError(f"check must be callable, got {check!r}")
    if check not in _REGISTERED_CHECKS:
        _REGISTERED_CHECKS.append(check)


#: keys a sweep may stack (``stack=[...]``): values that change no shape and no code
#: path of a stage, so runs differing in them can be stacked (the offline stage's
#: StackedOfflineTrainer stacks runs differing in seed, rho and gamma).
STACKABLE_KEYS: tuple = ("seed", "algo.gamma", *(f"algo.{k}.rho" for k in METHOD_LABELS))


def _check_names(field: str, values: Any, allowed: tuple, what: str, noun: str) -> List[str]:
    """``values`` as a list of str, each in ``allowed`` and none twice, else a ValueError naming ``field``."""
    if isinstance(values, str) or not hasattr(values, "__iter__"):
        raise ValueError(f"{field}={values!r} is not a list; expected a list of some of {list(allowed)}")
    names = [str(v) for v in values]
    for v in names:
        if v not in allowed:
            raise ValueError(f"{field}={names}: {v!r} {what}; allowed {noun}: {list(allowed)}")
    dup = sorted({v for v in names if names.count(v) > 1})
    if dup:
        raise ValueError(f"{field}={names} names {dup} more than once")
    return names


def validate_stack(keys: Any) -> List[str]:
    """Checks a ``stack`` list (every entry in :data:`STACKABLE_KEYS`, no repeats).

    Args:
        keys: the ``stack`` value (list of config keys).

    Returns:
        The keys as a list of str.

    Raises:
        ValueError: naming the bad entry and the allowed keys.
    """
    return _check_names("stack", keys or [], STACKABLE_KEYS,
                        "cannot be stacked (it may change shapes or code paths)", "keys")


def validate_stack_stages(stages: Any) -> List[str]:
    """Checks a ``stack_stages`` list (every entry in :data:`STACK_STAGES`, no repeats).

    Args:
        stages: the ``stack_stages`` value (list of stage names).

    Returns:
        The stage names as a list of str.

    Raises:
        ValueError: naming the bad entry and the allowed stages.
    """
    return _check_names("stack_stages", stages, STACK_STAGES, "is not a stage a stacked sweep can stack", "stages")


#: root keys renamed since runs were first written, old name -> new name (the ``.hydra/config.yaml``
#: of an older run holds ``vectorize: []``, the key that is now ``stack``).
RENAMED_ROOT_KEYS: dict = {"vectorize": "stack"}


def rename_old_root_keys(cfg: Any) -> Any:
    """``cfg`` with the old names of :data:`RENAMED_ROOT_KEYS` replaced by the new ones.

    Args:
        cfg: a root config as a mapping or a ``DictConfig`` (e.g. an older run's config.yaml).

    Returns:
        ``cfg`` itself when it holds no old name, else a renamed copy (a dict, or a ``DictConfig``
        for a ``DictConfig``).

    Raises:
        ValueError: ``cfg`` holds both the old and the new name of a key.
    """
    import copy

    from omegaconf import DictConfig, open_dict

    old = [k for k in RENAMED_ROOT_KEYS if k in cfg]
    if not old:
        return cfg
    both = [k for k in old if RENAMED_ROOT_KEYS[k] in cfg]
    if both:
        raise ValueError(f"the config holds both {both} and their new names {[RENAMED_ROOT_KEYS[k] for k in both]}; "
                         "expected only the new ones")
    if isinstance(cfg, DictConfig):
        out = copy.deepcopy(cfg)
        with open_dict(out):
            for k in old:
                out[RENAMED_ROOT_KEYS[k]] = out.pop(k)
        return out
    return {RENAMED_ROOT_KEYS.get(k, k): v for k, v in cfg.items()}


#: device types the stages can run on (torch's other backends are not supported by the pipeline).
DEVICE_TYPES: tuple = ("cpu", "cuda", "mps")


def validate_device(value: Any, key: str = "device") -> Any:
    """Parses the ``device`` config value and checks that this machine has that device.

    Args:
        value: a device string such as ``"cpu"``, ``"cuda"``, ``"cuda:1"`` or ``"mps"``.
        key: the config key, for the error message.

    Returns:
        The ``torch.device``.

    Raises:
        ValueError: naming ``key`` and ``value`` when the string is malformed, names a device type
            other than :data:`DEVICE_TYPES`, or names a device this machine lacks (e.g.
            ``device=cuda`` without CUDA, or ``cuda:3`` on a machine with two GPUs).
    """
    import torch

    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{key}={value!r} is not a device; expected a string such as 'cpu', 'cuda' or 'cuda:0'")
    try:
        device = torch.device(value)
    except (RuntimeError, ValueError, TypeError) as err:
        raise ValueError(f"{key}={value!r} is not a valid torch device string ({err}); "
                         "expected e.g. 'cpu', 'cuda' or 'cuda:0'") from None
    if device.type not in DEVICE_TYPES:
        raise ValueError(f"{key}={value!r} names device type {device.type!r}; expected one of {list(DEVICE_TYPES)}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{key}={value!r} needs CUDA, which is not available on this machine "
                             f"(torch {torch.__version__}, CUDA build: {torch.version.cuda}); use {key}=cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise ValueError(f"{key}={value!r} names CUDA device {device.index}, but this machine has {count} "
                             f"(indices 0..{count - 1})")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{key}={value!r} needs Apple's MPS backend, which is not available on this machine; "
                         f"use {key}=cpu")
    return device


def _validate_known_keys(node: Any, prefix: str = "") -> None:
    """Refuses a key added to a group of the schema: hydra's ``+key=value`` adds one even to a
    structured node (``+algo.nokey=1``), where it would change artefact keys and do nothing else."""
    import dataclasses

    from omegaconf import DictConfig, OmegaConf

    schema = OmegaConf.get_type(node)
    known = {f.name for f in dataclasses.fields(schema)} if dataclasses.is_dataclass(schema) else None
    for key in node.keys():
        if known is not None and key not in known:
            raise ValueError(f"{prefix}{key} is not a key of {schema.__name__}; expected one of {sorted(known)}")
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_none() and not child._is_missing():
            _validate_known_keys(child, f"{prefix}{key}.")


def _validate_choices(cfg: Any) -> None:
    validate_env_choices(cfg)
    validate_model_choices(cfg)
    validate_collector_choices(cfg)
    validate_behavior_choices(cfg)
    validate_logger(cfg)


def _validate_budgets(cfg: Any) -> None:
    """Budgets, step counts and sizes >= 1; rates and coefficients in their ranges."""
    at_least("num_threads", cfg.num_threads, 0)
    validate_collector_sizes(cfg)
    validate_model_sizes(cfg)
    validate_behavior_sizes(cfg)
    validate_algo_sizes(cfg)
    validate_eval_sizes(cfg)
