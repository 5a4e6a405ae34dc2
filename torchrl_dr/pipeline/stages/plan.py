"""What a stage's plan is, and the run-level context every stage module plans from.

Each stage module exposes a plan function ``<stage>_plans(ctx, resolved) -> list[StagePlan]``:
for one run (``ctx``, a :class:`RunContext`) and the artefacts of the stages before it
(``resolved``, by plan name), the plans of its stage: the stage name, the content key (built by
:mod:`torchrl_dr.pipeline.keys`), the upstream artefacts that key names, and the stage function
that computes the artefact. The runner (:mod:`torchrl_dr.pipeline.runner`) only loops over them.

A plan's key needs only the key hashes of its upstream artefacts, so the plans of a run can be
listed before anything runs: each upstream is then a :class:`PlannedArtefact` (where a run
alone stores it, under which hash). Running a plan needs the real :class:`Artefact`\\ s.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

from omegaconf import DictConfig, OmegaConf

from torchrl_dr import registry
from torchrl_dr.envs import SimulatorEnv
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.eval.harness import EvalMethod
from torchrl_dr.loggers import make_logger
from torchrl_dr.pipeline.artefacts import Artefact
from torchrl_dr.pipeline.config import METHOD_LABELS, PLANNER_LABELS, ZERO_ACTION_LABEL
from torchrl_dr.pipeline.keys import device_key
from torchrl_dr.pipeline.stages.common import StageFn, build_simulator, stage_seed

__all__ = ["PlannedArtefact", "ArtefactRef", "Stackable", "StagePlan", "RunContext", "plain"]


def plain(node: Any) -> Any:
    """A config node as plain containers (what keys hold); anything else as it is."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


@dataclass(frozen=True)
class PlannedArtefact:
    """An artefact before its stage ran: where a run alone stores it and under which key hash.

    Attributes:
        stage: the stage name.
        path: ``<artefact root>/<stage>-<key hash>``.
        key_hash: the hash of the plan's key.
    """

    stage: str
    path: Path
    key_hash: str


#: an upstream artefact as a plan reads it: finished, or only planned (its hash and path).
ArtefactRef = Union[Artefact, PlannedArtefact]


@dataclass(frozen=True)
class Stackable:
    """What a group of runs (:func:`torchrl_dr.pipeline.runner.run_group`) needs to compute a plan
    for several runs at once, at one of its stacking points.

    Attributes:
        point: the stacking point: ``sac``, ``offline`` or ``planner``.
        config: the stage's typed config (``SACStageConfig``, ``OfflineStageConfig``, ``PlannerStageConfig``).
        env_factory: SAC: ``() -> (env, true_sim)``, the env it trains on.
        logger_factory: SAC: ``directory -> Logger | None`` of the stage.
    """

    point: str
    config: Any
    env_factory: Callable[[], tuple[Any, Any]] | None = field(default=None, repr=False)
    logger_factory: Callable[[Path], Any] | None = field(default=None, repr=False)


@dataclass(frozen=True)
class StagePlan:
    """One stage of one run, before it runs.

    Attributes:
        stage: the stage name (the artefact directory's prefix).
        key: the artefact's content key.
        upstream: the upstream artefacts the key names, by the key entry naming them (``mvr``,
            ``behavior``, ``upstream``, ``dataset``; the evaluation: every artefact of the run by
            plan name).
        run: the stage function ``(out_dir, work_dir) -> meta`` that computes the artefact.
        name: the plan's name in the run (unique): the stage, or the method / planner it trains
            (``fqi``, ``mvr_rfvi``), or ``dataset_<source>@<epsilon>``; the name a stacking point
            sends its artefact back under.
        stackable: set for the plans a group of runs may compute together (see :class:`Stackable`).
        evaluated: ``artefact -> EvalMethod``: the policy the evaluation rolls out, for the stages
            that train one (offline methods, planners).
    """

    stage: str
    key: Mapping[str, Any]
    upstream: Mapping[str, ArtefactRef]
    run: StageFn = field(repr=False)
    name: str = ""
    stackable: Stackable | None = None
    evaluated: Callable[[Artefact], EvalMethod] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", self.stage)


@dataclass(frozen=True)
class RunContext:
    """What every stage of one run plans from: the run's settings and which stages it needs.

    Built by :meth:`from_config` from the validated root config.

    Attributes:
        cfg: the root config (typed ``DictConfig``).
        run_dir: the run's output directory.
        log: the line logger.
        env_cfg: the ``env`` config as plain containers (as keys hold it).
        seed: the run's master seed.
        device: where the stages compute.
        on_dev: the device's entry in keys (``{}`` on the CPU).
        nominal: the nominal simulator P^o (never queried by the plans).
        kind: the behaviour policy's kind (``sac`` or ``mpc``).
        online_label: the online baseline's label.
        wanted: the labels of the methods to evaluate.
        enabled: the offline methods to train (``algo.<method>`` nodes, by config key).
        planners: the planners to fit (``algo.<planner>`` nodes, by config key).
        need_true_policy: a SAC on P^o is needed (the online baseline, or data from P^o).
        need_model_policy: a SAC on the learned model is needed (data from the model).
        logger_cfg: the ``logger`` config (plain), or None.
        backend: ``logger.backend`` (``csv`` when unset).
    """

    cfg: DictConfig
    run_dir: Path
    log: Callable[[str], None] = field(repr=False)
    env_cfg: Mapping[str, Any]
    seed: int
    device: str
    on_dev: Mapping[str, str]
    nominal: Simulator = field(repr=False)
    kind: str
    online_label: str
    wanted: frozenset[str]
    enabled: Mapping[str, Any]
    planners: Mapping[str, Any]
    need_true_policy: bool
    need_model_policy: bool
    logger_cfg: Mapping[str, Any] | None
    backend: str

    @classmethod
    def from_config(cls, cfg: DictConfig, run_dir: Path, log: Callable[[str], None]) -> "RunContext":
        """The context of a run of the (validated) root config ``cfg`` in ``run_dir``.

        Raises:
            ValueError: ``eval.methods`` names a label no method has.
        """
        env_cfg = plain(cfg.env)
        device = str(cfg.device) if "device" in cfg else "cpu"
        nominal = build_simulator(env_cfg)
        kind = cfg.behavior.kind
        online_label = registry.online_label(kind)
        all_labels = [METHOD_LABELS[k] for k in METHOD_LABELS] + [PLANNER_LABELS[k] for k in PLANNER_LABELS] + [
            online_label, ZERO_ACTION_LABEL]
        # a tagged planner variant ("MVR+RFVI [price]") is asked for by its method's label
        wanted = {m.split(" [")[0] for m in cfg.eval.methods} if len(cfg.eval.methods) > 0 else set(all_labels)
        unknown = wanted - set(all_labels)
        if unknown:
            raise ValueError(f"eval.methods names {sorted(unknown)}, expected some of {all_labels}")
        # only what the evaluated methods need is trained (e.g. a sweep over MVR+RFQI's rho)
        enabled = {k: getattr(cfg.algo, k) for k in METHOD_LABELS
                   if getattr(cfg.algo, k).enabled and METHOD_LABELS[k] in wanted}
        planners = {k: getattr(cfg.algo, k) for k in PLANNER_LABELS
                    if getattr(cfg.algo, k).enabled and PLANNER_LABELS[k] in wanted}
        logger_cfg = plain(cfg.logger) if "logger" in cfg else None
        return cls(
            cfg=cfg, run_dir=Path(run_dir), log=log, env_cfg=env_cfg, seed=int(cfg.seed), device=device,
            on_dev=device_key(device),  # {} on the CPU: the keys (and hashes) of earlier versions
            nominal=nominal, kind=kind, online_label=online_label, wanted=frozenset(wanted), enabled=enabled,
            planners=planners,
            need_true_policy=online_label in wanted or any(m.data == "simulator" for m in enabled.values()),
            need_model_policy=any(m.data == "model" for m in enabled.values()),
            logger_cfg=logger_cfg, backend=str(logger_cfg.get("backend", "csv")) if logger_cfg else "csv")

    def logger_for(self, stage: str) -> Callable[[Path], Any]:
        """The ``logger`` config's TorchRL logger of one training stage (CSV: in its artefact)."""
        return lambda out: make_logger(self.logger_cfg, stage, out / "logs", self.run_dir)

    def true_env(self, tag: str = "env") -> tuple[SimulatorEnv, Simulator]:
        """A fresh P^o as a TorchRL env (its generator seeded by ``tag``), with its simulator (the counter)."""
        sim = build_simulator(self.env_cfg)
        return SimulatorEnv(sim, seed=stage_seed(self.seed, "true_env", tag)), sim
