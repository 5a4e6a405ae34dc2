"""One home for the names the project knows: systems, divergences and methods.

Every table that used to be repeated across modules (the simulator classes, the gymnasium ids,
the GP hyperparameter lookups, the paper's MVR budgets, the divergence list, the method labels and
their order in tables and plots) is read from here. This module imports neither torch nor the
simulators at import time: entries name their classes by dotted path and resolve them on use, so
:mod:`torchrl_dr.config` (and any tool that only needs names) stays light.

Adding a simulator: one module ``torchrl_dr/envs/<name>.py`` with a
:class:`~torchrl_dr.envs.Simulator` subclass, one :class:`System` entry in :data:`SYSTEMS` (its GP
hyperparameters inline or as a key of :data:`torchrl_dr.gp_hyperparams.HYPERPARAMS`), and its
conf files (``conf/env/<name>.yaml``, ``algo/``, ``eval/``, ``experiment/``); see
docs/CONTRACTS.md, "Adding a simulator".

Adding a method: one :class:`Method` entry in :data:`METHODS` (its label, its place in the order,
its data source and whether it is robust); an offline method also needs its ``algo.<key>``
settings in :class:`torchrl_dr.config.AlgoConfig`.

Glossary (code name -> paper symbol):
    System.budget: n, the MVR queries of the true simulator the paper used (60 / 150 / 2000).
    System.state_dim, System.action_dim: d = dim(S) and dim(A).
    DIVERGENCES: the divergences D of the uncertainty set P(s, a) = {p : D(p, P_f(s, a)) <= rho}.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from torchrl_dr.gp_hyperparams import HYPERPARAMS

__all__ = [
    "System",
    "SYSTEMS",
    "system",
    "system_names",
    "GYM_IDS",
    "DIVERGENCES",
    "check_divergence",
    "Method",
    "METHODS",
    "method",
    "method_labels",
    "method_order",
    "method_sort_key",
    "offline_method_labels",
    "online_label",
]


def _resolve(path: str) -> Any:
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


# ---------------------------------------------------------------------- systems
@dataclass(frozen=True)
class System:
    """One simulator of the paper and everything keyed by its name.

    Attributes:
        name: the simulator name (``env.name`` in the config, ``Simulator.name``).
        simulator: ``"module:Class"`` of its :class:`~torchrl_dr.envs.Simulator` subclass.
        gym_id: its gymnasium id (registered by :func:`torchrl_dr.envs.register_gym_envs`).
        state_dim: d = dim(S).
        action_dim: dim(A).
        angle_dims: state coordinates that are angles (wrapped to [-pi, pi)).
        budget: the paper's MVR budget n.
        behavior: the paper's behaviour policy / online baseline (``sac`` or ``mpc``).
        experiment: its conf ``experiment`` preset (``conf/experiment/<name>.yaml``).
        eval_configs: its conf ``eval`` groups (the paper's perturbation grids).
        hyperparams: its GP hyperparameters: a key of
            :data:`torchrl_dr.gp_hyperparams.HYPERPARAMS` ("" = ``name``), or the mapping itself
            (``lengthscales`` [ds][ds + da], ``signal_std`` [ds], ``noise_std``), so that a new
            system needs no other file.
    """

    name: str
    simulator: str
    gym_id: str
    state_dim: int
    action_dim: int
    angle_dims: tuple[int, ...]
    budget: int
    behavior: str
    experiment: str
    eval_configs: tuple[str, ...]
    hyperparams: str | Mapping[str, Any] = ""

    @property
    def simulator_cls(self) -> type:
        """The simulator class (imported on first use)."""
        return _resolve(self.simulator)

    @property
    def gp_hyperparams(self) -> dict:
        """Its GP hyperparameters (``lengthscales``, ``signal_std``, ``noise_std``), a copy."""
        if isinstance(self.hyperparams, Mapping):
            hp = self.hyperparams
        else:
            hp = HYPERPARAMS[self.hyperparams or self.name]
        return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in hp.items()}

    @property
    def horizon(self) -> int:
        """The episode horizon H (the simulator class's ``horizon``)."""
        return int(self.simulator_cls.horizon)


SYSTEMS: dict[str, System] = {
    s.name: s
    for s in (
        System("pendulum", "torchrl_dr.envs.pendulum:PendulumSimulator", "torchrl_dr/Pendulum-v0",
               state_dim=2, action_dim=1, angle_dims=(0,), budget=60, behavior="sac",
               experiment="pendulum", eval_configs=("pendulum_length", "pendulum_action")),
        System("cartpole", "torchrl_dr.envs.cartpole:CartpoleSimulator", "torchrl_dr/Cartpole-v0",
               state_dim=4, action_dim=1, angle_dims=(2,), budget=150, behavior="mpc",
               experiment="cartpole", eval_configs=("cartpole",)),
        System("reacher", "torchrl_dr.envs.reacher:ReacherSimulator", "torchrl_dr/Reacher-v0",
               state_dim=8, action_dim=2, angle_dims=(0, 1), budget=2000, behavior="sac",
               experiment="reacher", eval_configs=("reacher",)),
    )
}

#: gymnasium id -> simulator name.
GYM_IDS: dict[str, str] = {s.gym_id: s.name for s in SYSTEMS.values()}


def system_names() -> list[str]:
    """The registered simulator names, in registry order."""
    return list(SYSTEMS)


def system(name: str) -> System:
    """The :class:`System` called ``name``.

    Raises:
        ValueError: ``name`` is not registered (the message lists the registered names).
    """
    if name not in SYSTEMS:
        raise ValueError(f"unknown simulator {name!r}; expected one of {system_names()}")
    return SYSTEMS[name]


# ---------------------------------------------------------------------- divergences
#: the divergences of the uncertainty set (total variation, Kullback-Leibler, chi-square).
DIVERGENCES: tuple[str, ...] = ("tv", "kl", "chi2")


def check_divergence(divergence: str) -> str:
    """Returns ``divergence`` if registered.

    Raises:
        ValueError: naming the value and the registered divergences.
    """
    if divergence not in DIVERGENCES:
        raise ValueError(f"divergence must be one of {DIVERGENCES}, got {divergence!r}")
    return divergence


# ---------------------------------------------------------------------- methods
@dataclass(frozen=True)
class Method:
    """One method of the experiments: how it is named, ordered, fed and whether it is robust.

    Attributes:
        label: the label in ``results.csv`` (``method`` column), tables and plots.
        order: its position in tables and plots (smaller first).
        key: its config key (``algo.<key>``), or None for the online baselines.
        data: where its data comes from: ``model`` (the learned model f_hat_n), ``simulator``
            (the true simulator P^o) or ``none``.
        robust: optimises the worst case over the uncertainty set.
        kind: ``offline`` (a loss trained on an offline dataset), ``planner`` (robust / nominal
            value iteration on the learned model), ``online`` (the SAC / MPC baseline on P^o) or
            ``reference`` (a fixed policy).
    """

    label: str
    order: int
    key: str | None = None
    data: str = "none"
    robust: bool = False
    kind: str = "offline"


#: every method, in table order: the planners on the learned model (``algo.mvr_rfvi`` /
#: ``algo.mvr_fvi``), the paper's offline and online methods, and the zero-action reference.
METHODS: tuple[Method, ...] = (
    Method("MVR+RFVI", 10, "mvr_rfvi", data="model", robust=True, kind="planner"),
    Method("MVR+FVI", 20, "mvr_fvi", data="model", robust=False, kind="planner"),
    Method("MVR+RFQI", 30, "mvr_rfqi", data="model", robust=True, kind="offline"),
    Method("MVR+FQI", 40, "mvr_fqi", data="model", robust=False, kind="offline"),
    Method("SAC", 50, None, data="simulator", robust=False, kind="online"),
    Method("MPC", 51, None, data="simulator", robust=False, kind="online"),
    Method("RFQI", 60, "rfqi", data="simulator", robust=True, kind="offline"),
    Method("FQI", 70, "fqi", data="simulator", robust=False, kind="offline"),
    Method("zero-action", 80, "zero_action", data="none", robust=False, kind="reference"),
)

_BY_LABEL = {m.label: m for m in METHODS}


def method(label_or_key: str) -> Method:
    """The :class:`Method` with this label (``"MVR+RFQI"``) or config key (``"mvr_rfqi"``).

    Raises:
        ValueError: neither a registered label nor key.
    """
    if label_or_key in _BY_LABEL:
        return _BY_LABEL[label_or_key]
    for m in METHODS:
        if m.key is not None and m.key == label_or_key:
            return m
    raise ValueError(f"unknown method {label_or_key!r}; expected a label in {method_order()} "
                     f"or a key in {[m.key for m in METHODS if m.key]}")


def method_order() -> list[str]:
    """Every registered label, in table order."""
    return [m.label for m in sorted(METHODS, key=lambda m: m.order)]


def method_sort_key(label: str) -> tuple[int, str]:
    """Sort key of a method label: registered labels in table order, unknown ones after, by name."""
    # a tagged variant of a method ("MVR+RFVI [price]") sorts with its method
    m = _BY_LABEL.get(label) or _BY_LABEL.get(label.split(" [")[0])
    return (m.order if m is not None else 10**9, label)


def method_labels(kind: str | None = None) -> dict[str, str]:
    """Config key -> label of the methods with a key (of one ``kind`` if given), in table order."""
    return {m.key: m.label for m in sorted(METHODS, key=lambda m: m.order)
            if m.key is not None and (kind is None or m.kind == kind)}


def offline_method_labels() -> dict[str, str]:
    """Config key -> label of the offline methods (``algo.<key>`` in the config), in table order."""
    return method_labels("offline")


def online_label(behavior: str) -> str:
    """Label of the online baseline of a behaviour kind (``sac`` -> ``SAC``, ``mpc`` -> ``MPC``).

    Raises:
        ValueError: an unknown behaviour kind.
    """
    labels = {"sac": "SAC", "mpc": "MPC"}
    if behavior not in labels:
        raise ValueError(f"behavior.kind={behavior!r} is not valid; expected one of {sorted(labels)}")
    return labels[behavior]
