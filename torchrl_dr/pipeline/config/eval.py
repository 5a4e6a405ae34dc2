"""Schema of the ``eval`` group (the perturbation sweeps and the evaluation protocol) and its checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Dict, List

from torchrl_dr.pipeline.config.checks import METHOD_LABELS, PLANNER_LABELS, ZERO_ACTION_LABEL, at_least, choice
from torchrl_dr.pipeline.config.env import nominal_simulator

if TYPE_CHECKING:
    from torchrl_dr.envs.simulator import Simulator
    from torchrl_dr.eval.harness import EvalProtocol

__all__ = ["PerturbationConfig", "EvalConfig", "eval_protocol", "perturbation_configs", "RANDOM_ACTION_KNOB",
           "evaluation_simulator", "validate_perturbations", "online_label", "validate_eval_methods",
           "validate_eval_sizes"]


@dataclass
class PerturbationConfig:
    """One perturbation sweep of the evaluation.

    Attributes:
        knob: a simulator constant (any name in ``sim.params``), several comma-separated
            constants changed together (``stiffness0,stiffness1``), or ``random_action`` (with
            probability ``value`` the applied action is uniform in the action box).
        values: the swept values (relative p, or absolute values, or probabilities).
        mode: ``relative`` (knob = nominal * (1 + p), the paper's protocol) or ``absolute``
            (knob = value; needed when the nominal value is 0, e.g. Reacher's stiffness).
        fixed: other knobs set for the whole sweep (e.g. Reacher's ``springref``).
    """

    knob: str = "l"
    values: List[float] = field(default_factory=lambda: [0.0])
    mode: str = "relative"
    fixed: Dict[str, float] = field(default_factory=dict)


@dataclass
class EvalConfig:
    """The perturbation evaluation on the true simulator.

    Attributes:
        episodes: episodes per (method, perturbation, value) point (20 in the paper).
        perturbations: name -> sweep; the name is the CSV ``perturbation`` column.
        methods: labels to evaluate (empty = every method); only the stages these need run
            (a sweep over MVR+RFQI's rho trains neither the SAC baseline nor RFQI / FQI).
        plot: write the report's PNG plots.
        policy_samples: candidate actions the offline methods' BCQ policy decodes per state,
            perturbs and ranks by Q_1 (the argmax is the action). The released RFQI
            ``select_action`` uses 100; 10 here by default (10x cheaper evaluation, see
            the research log, notes/2026-12-23-report-log.md, for the measured difference).
        zero_action: also evaluate the do-nothing reference (the action at the centre of the
            action box, 0 queries), whatever ``methods`` holds.
        protocol: the evaluation protocol's name, the CSV ``protocol`` column: ``paper_text`` (the
            default: the system's own start distribution at the training nominal) or the name of
            the protocol that ``start`` / ``nominal`` define (``released_code`` for the authors'
            released evaluation, ``eval=<system>_released``).
        start: an explicit start distribution of the episodes, one entry per state coordinate
            (``Simulator.state_names``; derived ones excluded): ``{uniform: [low, high]}`` or
            ``{normal: [mean, std]}``. Empty (the default): the system's own. On the command line a
            whole mapping is given with ``+``: ``+eval.start={theta: {uniform: [-0.05, 0.05]}, ...}``.
        nominal: knobs of the evaluation's nominal model (e.g. Cartpole ``{pole_length: 0.5,
            g: 9.8}``; ``+eval.nominal={...}`` on the command line); relative perturbations are taken
            around it. Empty: the training nominal.
            Training, data and MPC's planning model stay on ``env``.
    """

    episodes: int = 20
    # Dict[str, Any] rather than Dict[str, PerturbationConfig]: OmegaConf cannot add a typed
    # entry from the command line (``+eval.perturbations.mass={knob: m, values: [0, 1]}``); each
    # entry is merged into the PerturbationConfig schema by ``perturbation_configs`` instead,
    # which rejects unknown keys and wrong types before any work starts.
    perturbations: Dict[str, Any] = field(default_factory=dict)
    methods: List[str] = field(default_factory=list)
    plot: bool = True
    policy_samples: int = 10
    zero_action: bool = True
    protocol: str = "paper_text"
    start: Dict[str, Any] = field(default_factory=dict)
    nominal: Dict[str, float] = field(default_factory=dict)


def eval_protocol(cfg: Any) -> EvalProtocol:
    """The :class:`~torchrl_dr.eval.harness.EvalProtocol` of ``cfg.eval``.

    Raises:
        ValueError: naming the key, on a malformed protocol name, a start or nominal set under
            ``paper_text``.
    """
    from omegaconf import OmegaConf

    from torchrl_dr.eval.harness import EvalProtocol

    def plain(node: Any) -> Any:
        return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node

    ev = cfg.eval
    try:
        return EvalProtocol(name=ev.get("protocol", "paper_text"), start=plain(ev.get("start", {})) or None,
                            nominal=plain(ev.get("nominal", {})) or {})
    except ValueError as err:
        raise ValueError(f"eval.protocol={ev.get('protocol')!r}: {err}") from None


#: ``perturbation.knob`` value that perturbs the action instead of a simulator constant.
RANDOM_ACTION_KNOB = "random_action"


def evaluation_simulator(cfg: Any) -> Simulator:
    """The evaluation's nominal simulator (``eval.nominal`` knobs and ``eval.start``), checked."""
    protocol = eval_protocol(cfg)
    sim = nominal_simulator(cfg)
    for k, v in protocol.nominal.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise ValueError(f"eval.nominal.{k}={v!r}: expected a number")
    try:
        sim = sim.with_params(**{str(k): float(v) for k, v in protocol.nominal.items()})
    except ValueError as err:
        raise ValueError(f"eval.nominal={dict(protocol.nominal)!r} for env.name={cfg.env.name!r}: {err}") from None
    try:
        return sim.with_start(dict(protocol.start)) if protocol.start else sim
    except ValueError as err:
        msg = str(err)
        raise ValueError(f"eval.{msg}" if msg.startswith("start") else f"eval.start: {msg}") from None


def validate_perturbations(cfg: Any) -> None:
    """Each sweep's mode, values, knob names and fixed keys, by building its simulators (no query)."""
    from torchrl_dr.eval.harness import Perturbation, evaluation_sims

    perts = perturbation_configs(cfg)
    if not perts:
        raise ValueError("eval.perturbations is empty; expected at least one sweep (name -> {knob, values})")
    nominal = evaluation_simulator(cfg)
    valid_knobs = sorted(nominal.params)
    for name, p in perts.items():
        key = f"eval.perturbations.{name}"
        choice(f"{key}.mode", p.mode, "perturbation.mode")
        values = list(p["values"])
        if len(values) == 0:
            raise ValueError(f"{key}.values is empty; expected at least one value")
        if not all(math.isfinite(float(v)) for v in values):
            raise ValueError(f"{key}.values={values} must be finite numbers")
        if p.knob == RANDOM_ACTION_KNOB and not all(0.0 <= v <= 1.0 for v in values):
            raise ValueError(f"{key}.values={values} must be probabilities in [0, 1] for knob=random_action")
        knobs = [k.strip() for k in str(p.knob).split(",")]
        if p.knob != RANDOM_ACTION_KNOB:
            bad = [k for k in knobs if k not in nominal.params]
            if bad:
                raise ValueError(f"{key}.knob={p.knob!r} names unknown knob(s) {bad} for env.name={cfg.env.name!r}; "
                                 f"expected {RANDOM_ACTION_KNOB!r} or comma-separated names among {valid_knobs}")
        unknown_fixed = [k for k in p.fixed if k not in nominal.params]
        if unknown_fixed:
            raise ValueError(f"{key}.fixed has unknown knob(s) {unknown_fixed} for env.name={cfg.env.name!r}; "
                             f"expected names among {valid_knobs}")
        try:
            evaluation_sims(nominal, Perturbation(name=str(name), knob=p.knob, values=values, mode=p.mode,
                                                  fixed=dict(p.fixed)))
        except ValueError as err:
            raise ValueError(f"{key} (knob={p.knob!r}, mode={p.mode!r}, values={values}, fixed={dict(p.fixed)}) "
                             f"gives no valid simulator: {err}") from None


def online_label(cfg: Any) -> str:
    """The label of the online method the run trains on P^o: ``SAC`` or ``MPC`` (``behavior.kind``)."""
    return "SAC" if cfg.behavior.kind == "sac" else "MPC"


def validate_eval_methods(cfg: Any) -> None:
    """``eval.methods`` names known labels, and at least one method is left to train and evaluate."""
    labels = ([METHOD_LABELS[k] for k in METHOD_LABELS] + [PLANNER_LABELS[k] for k in PLANNER_LABELS]
              + [online_label(cfg), ZERO_ACTION_LABEL])
    # a tagged planner variant ("MVR+RFVI [price]") is asked for by its method's label
    wanted = {m.split(" [")[0] for m in cfg.eval.methods} if len(cfg.eval.methods) > 0 else set(labels)
    unknown = sorted(wanted - set(labels))
    if unknown:
        raise ValueError(f"eval.methods={list(cfg.eval.methods)} names {unknown}; expected some of {labels} "
                         f"(behavior.kind={cfg.behavior.kind!r})")
    runnable = ([METHOD_LABELS[k] for k in METHOD_LABELS if getattr(cfg.algo, k).enabled]
                + [PLANNER_LABELS[k] for k in PLANNER_LABELS if getattr(cfg.algo, k).enabled] + [online_label(cfg)])
    if cfg.eval.zero_action:
        runnable.append(ZERO_ACTION_LABEL)
    if not wanted & set(runnable) and not cfg.eval.zero_action:
        raise ValueError(f"eval.methods={sorted(wanted)} leaves no method to evaluate: enabled methods are "
                         f"{runnable}")


def validate_eval_sizes(cfg: Any) -> None:
    """Episodes per perturbation value and policy samples >= 1."""
    at_least("eval.episodes", cfg.eval.episodes, 1)
    at_least("eval.policy_samples", cfg.eval.policy_samples, 1)


def perturbation_configs(cfg: Any) -> Dict[str, Any]:
    """The ``eval.perturbations`` entries merged into the :class:`PerturbationConfig` schema.

    Args:
        cfg: the root config.

    Returns:
        name -> typed DictConfig of :class:`PerturbationConfig` (defaults filled in).

    Raises:
        ValueError: naming the entry, on an unknown key or a value of the wrong type.
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    out = {}
    for name, p in cfg.eval.perturbations.items():
        try:
            out[str(name)] = OmegaConf.merge(OmegaConf.structured(PerturbationConfig), p)
        except OmegaConfBaseException as err:
            raise ValueError(
                f"eval.perturbations.{name}={p!r} does not match the PerturbationConfig schema "
                f"(knob, values, mode, fixed): {err}"
            ) from None
    return out
