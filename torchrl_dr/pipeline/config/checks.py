"""The schema's shared checks: the method labels, the valid choices of every key (the library's own choice tuples,
not copies) and the range checks the group modules call.
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Optional

from torchrl_dr import registry
from torchrl_dr.collectors.mvr import STRATEGIES
from torchrl_dr.envs.gp_env import MODEL_MODES
from torchrl_dr.loggers import LOGGER_BACKENDS
from torchrl_dr.models.gp import MEAN_KERNELS
from torchrl_dr.objectives.functional import RHO_RANGES
from torchrl_dr.objectives.rfqi import TV_FLOORS, TV_TARGETS
from torchrl_dr.planners.build import ROUTES, VALUES
from torchrl_dr.planners.fvi import TARGETS
from torchrl_dr.theory.radius import RADIUS_RULES
from torchrl_dr.trainers.offline import TARGET_UPDATES
from torchrl_dr.trainers.sac import UPDATE_IMPLS

__all__ = ["METHOD_LABELS", "PLANNER_LABELS", "ZERO_ACTION_LABEL", "VALID_CHOICES", "RHO_RANGES",
           "SINGLE_SAMPLE_DIVERGENCES", "choice", "at_least", "positive", "in_range", "check_tag", "check_radius_grid",
           "check_price_fraction", "check_calibration_delta"]


#: config key of each offline method (``algo.<key>``) -> the label the paper uses (CSV ``method``
#: column); a view of :data:`torchrl_dr.registry.METHODS` (the entries of kind ``offline``).
METHOD_LABELS: Dict[str, str] = registry.offline_method_labels()


#: config key of each planning method (robust planning on the learned model, ``algo.<key>``) ->
#: CSV label; a view of the registry's entries of kind ``planner``.
PLANNER_LABELS: Dict[str, str] = registry.method_labels("planner")


#: label of the do-nothing reference (action at the centre of the box, 0 queries).
ZERO_ACTION_LABEL: str = registry.method("zero_action").label


#: the valid values of each choice key, read from the library code that takes them (the schema's own
#: choices, ``model.hyperparameters``, ``behavior.kind``, ``method.data`` and ``perturbation.mode``, are
#: listed here). ``planner.target`` leaves out the planner's internal ``nominal`` target (a non-robust
#: planner, ``robust: false``, uses it whatever ``target`` says).
VALID_CHOICES: Dict[str, List[str]] = {
    "env.name": registry.system_names(),
    "model.hyperparameters": ["paper", "fit"],
    "model.mean_kernel": list(MEAN_KERNELS),
    "collector.strategy": list(STRATEGIES),
    "behavior.kind": ["sac", "mpc"],
    "behavior.dataset.model_mode": list(MODEL_MODES),
    "method.data": ["model", "simulator"],
    "method.divergence": list(registry.DIVERGENCES),
    "perturbation.mode": ["relative", "absolute"],
    "planner.target": [t for t in TARGETS if t != "nominal"],
    "planner.radius_rule": list(RADIUS_RULES),
    "planner.value": list(VALUES),
    "planner.route": list(ROUTES),
    "logger.backend": list(LOGGER_BACKENDS),
    "method.tv_target": list(TV_TARGETS),
    "method.tv_floor": list(TV_FLOORS),
    "method.radius_rule": list(RADIUS_RULES),
    "behavior.sac.update_impl": list(UPDATE_IMPLS),
    "planner.actor_critic.update_impl": list(UPDATE_IMPLS),
    "algo.target_update": list(TARGET_UPDATES),
}




#: divergences single-sample RFQI (``k_samples = 0``, a dual network eta(s, a)) supports, as
#: ``objectives.rfqi.RFQILoss(sample_mode="single")`` does; the others need K > 0 next-state samples.
SINGLE_SAMPLE_DIVERGENCES: tuple = ("tv",)


def choice(key: str, value: Any, kind: Optional[str] = None) -> None:
    """``value`` is one of ``VALID_CHOICES[kind or key]``."""
    valid = VALID_CHOICES[kind or key]
    if value not in valid:
        raise ValueError(f"{key}={value!r} is not valid; expected one of {valid}")


def at_least(key: str, value: Any, low: float) -> None:
    """``value >= low`` (and finite); ``low = 1`` for counts, ``0`` for optional counts."""
    if value is None or not math.isfinite(float(value)) or value < low:
        raise ValueError(f"{key}={value!r} must be >= {low:g}")


def positive(key: str, value: Any) -> None:
    """``value`` is a finite number > 0."""
    if value is None or not math.isfinite(float(value)) or not value > 0:
        raise ValueError(f"{key}={value!r} must be a finite number > 0")


def in_range(key: str, value: Any, low: float, high: float, low_open: bool, high_open: bool) -> None:
    """``value`` lies in the interval from ``low`` to ``high`` (each end open or closed)."""
    ok = value is not None and math.isfinite(float(value))
    ok = ok and (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
    if not ok:
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{key}={value!r} must lie in {interval}")


def check_tag(name: str, tag: str) -> None:
    """A variant tag becomes the ``[tag]`` of a CSV label: no commas, brackets or newlines."""
    if any(c in str(tag) for c in ",[]\n"):
        raise ValueError(f"{name}={tag!r} must not contain commas, brackets or newlines")


def check_radius_grid(key: str, radius_grid: Any) -> None:
    """The ``price`` radius rule's candidate radii (``radius_grid``) hold at least one radius."""
    if len(radius_grid) == 0:
        raise ValueError(f"{key}.radius_grid is empty; the price rule needs at least one radius")


def check_price_fraction(key: str, fraction: Any) -> None:
    """The ``price`` radius rule's allowed relative loss of return is >= 0."""
    if not 0.0 <= fraction:
        raise ValueError(f"{key}.price_fraction={fraction!r} must be >= 0")


def check_calibration_delta(key: str, delta: Any) -> None:
    """The ``calibrated`` radius rule's confidence level delta lies in (0, 1)."""
    if not 0.0 < delta < 1.0:
        raise ValueError(f"{key}.calibration_delta={delta!r} must be in (0, 1)")
