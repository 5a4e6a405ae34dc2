"""Schema of one offline method (``algo.mvr_rfqi`` / ``mvr_fqi`` / ``rfqi`` / ``fqi``) and its checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, List, Optional

from torchrl_dr.objectives.functional import rho_in_range
from torchrl_dr.pipeline.config.checks import (RHO_RANGES, SINGLE_SAMPLE_DIVERGENCES, VALID_CHOICES, at_least,
                                              check_calibration_delta, check_price_fraction, check_radius_grid,
                                              check_tag, choice, in_range)

__all__ = ["MethodConfig", "validate_method", "validate_radius_rule"]


@dataclass
class MethodConfig:
    """One offline method (MVR+RFQI, MVR+FQI, RFQI, FQI): its data and its loss.

    Attributes:
        enabled: train and evaluate this method.
        data: ``model`` (D generated on f_hat_n) or ``simulator`` (D generated on the true
            simulator P^o, every step a counted query).
        robust: RFQI (True) or FQI (False).
        steps: gradient updates.
        batch_size: minibatch size.
        rho: uncertainty-set radius rho (robust only).
        divergence: ``tv``, ``kl`` or ``chi2`` (robust only).
        k_samples: K next-state samples per (s, a) (K-sample target); 0 = single-sample
            RFQI with a dual network (TV only). K > 0 needs ``data: model``.
        epsilon: random-action probability of the data-generating epsilon-greedy rule.
        tv_target: per-sample TV target of single-sample RFQI (k_samples = 0):
            ``closed_form`` ((1 - rho) y + rho min(y, m), exact on deterministic data: the learned
            model's mean, a noise-free simulator), ``dual_clamped`` (the dual at the network's
            eta(s, a), clamped below at m: for stochastic data) or ``dual`` (the released RFQI's
            unclamped dual, kept for comparison). See :mod:`torchrl_dr.objectives.rfqi`.
        tv_floor: estimate of m, the lowest value the TV adversary moves mass to:
            ``state_sample`` (gamma * a low quantile of V over a fixed uniform sample of the state
            box), ``batch`` (minibatch minimum of y, kept for comparison) or ``zero`` (the released
            RFQI's convention).
        tv_floor_quantile: the quantile alpha in [0, 1) of ``state_sample`` (0 = the minimum).
        tv_floor_states: size of the fixed uniform state sample of ``state_sample``.
        tv_floor_every: updates between refreshes of the ``state_sample`` floor.
        tv_floor_clip: project the ``state_sample`` quantile onto the value range [0, 1 / (1 - gamma)]
            (default; on Cartpole the unclipped minimum over a uniform sample of the 4-D box, mostly
            off the data, ran the RFQI critics down to -92). ``false`` is the behaviour before the
            option existed; it is left out of the artefact key then, and wherever it has no effect
            (non-robust, K-sample, or another ``tv_floor``).
        value_clip: project V(s') onto the value range [0, 1 / (1 - gamma)] in every backup
            (``FQILoss(value_clip=True)``): on Cartpole the unprojected MVR+FQI critic ended at
            Q = 218-422, above the valid 100. Off by default; left out of the artefact key when off.
        model_horizon: H, the steps of each FQI backup (``FQILoss(model_horizon=H)``): H > 1 rolls
            f_hat's mean forward H - 1 steps from the data's s' with the target networks' greedy
            action, so that each refresh of the target networks propagates value H steps (model-based
            value expansion). Non-robust methods on ``data: model`` only (the data's own model; the
            robust targets are one-step operators). 1 (default) is the paper's one-step backup and is
            left out of the artefact key.
        num_target_actions_per_sample: decoded candidate actions per next-state atom in the
            K-sample target (None: the loss's ``num_target_actions``, 10). Fewer bias V(s'_k) low.
        radius_rule: how rho is chosen, with no true-environment query (robust methods on
            ``data: model`` only for the last two): ``fixed`` (``rho``), ``calibrated`` (a
            per-transition rho(s, a) from the GP posterior, as the planners' rule) or ``price``
            (train at rho -> 0 and at each ``radius_grid`` radius; keep the largest rho whose
            return on f_hat stays within ``price_fraction`` of the nominal one).
        radius_grid: candidate radii of the ``price`` rule.
        price_fraction: allowed relative loss of return on f_hat of the ``price`` rule.
        price_episodes: episodes on f_hat per candidate of the ``price`` rule.
        calibration_delta: delta of beta = Phi^-1(1 - delta / (2 d)) (``calibrated`` rule).
        tag: optional variant name: the CSV label becomes ``<method> [tag]`` (e.g. ``MVR+RFQI [price-0.1]``),
            so a variant's rows can sit beside the method's own. Not part of the artefact key.
    """

    enabled: bool = True
    data: str = "model"
    robust: bool = True
    steps: int = 5000
    batch_size: int = 100
    rho: float = 0.5
    divergence: str = "tv"
    k_samples: int = 0
    epsilon: float = 0.5
    tv_target: str = "closed_form"
    tv_floor: str = "state_sample"
    tv_floor_quantile: float = 0.0
    tv_floor_states: int = 1024
    tv_floor_every: int = 100
    tv_floor_clip: bool = True
    value_clip: bool = False
    model_horizon: int = 1
    num_target_actions_per_sample: Optional[int] = None
    radius_rule: str = "fixed"
    radius_grid: List[float] = field(default_factory=lambda: [0.02, 0.05, 0.1, 0.2, 0.5])
    price_fraction: float = 0.2
    price_episodes: int = 16
    calibration_delta: float = 0.05
    tag: str = ""


def validate_method(prefix: str, m: Any) -> None:
    """One offline method: data source, counts, epsilon, and the robust set (rho, divergence, K)."""
    choice(f"{prefix}.data", m.data, "method.data")
    choice(f"{prefix}.divergence", m.divergence, "method.divergence")
    at_least(f"{prefix}.steps", m.steps, 1)
    at_least(f"{prefix}.batch_size", m.batch_size, 1)
    at_least(f"{prefix}.k_samples", m.k_samples, 0)
    in_range(f"{prefix}.epsilon", m.epsilon, 0.0, 1.0, False, False)
    check_tag(f"{prefix}.tag", m.tag)
    if m.k_samples > 0 and m.data != "model":
        raise ValueError(
            f"{prefix}.k_samples={m.k_samples} needs data=model (K next-state samples come "
            f"from the learned model), got data={m.data!r}"
        )
    if not m.robust:
        return  # FQI: rho and divergence are not used
    low, high = RHO_RANGES[m.divergence]
    if not rho_in_range(m.rho, m.divergence):
        raise ValueError(
            f"{prefix}.rho={m.rho!r} is out of range for divergence={m.divergence!r}: expected rho in "
            f"({low:g}, {high:g}]" + ("" if math.isfinite(high) else " (finite)")
        )
    if m.k_samples == 0 and m.divergence not in SINGLE_SAMPLE_DIVERGENCES:
        raise ValueError(
            f"{prefix}.divergence={m.divergence!r} with {prefix}.k_samples=0 is not supported: single-sample RFQI "
            f"supports divergence in {list(SINGLE_SAMPLE_DIVERGENCES)}; {m.divergence} needs k_samples >= 1 "
            "(K next-state samples from the learned model, data=model)"
        )


def validate_radius_rule(k: str, m: Any) -> None:
    """Checks an offline method's radius rule (:class:`MethodConfig`), naming the key and its value."""
    from torchrl_dr.objectives.functional import check_rho

    rules = VALID_CHOICES["method.radius_rule"]
    if m.radius_rule not in rules:
        raise ValueError(f"{k}.radius_rule={m.radius_rule!r} is not valid; expected one of {rules}")
    if m.radius_rule == "fixed":
        return
    if not m.robust or m.data != "model":
        raise ValueError(f"{k}.radius_rule={m.radius_rule!r} needs a robust method on model data (it chooses rho "
                         f"from the GP f_hat), got robust={m.robust}, data={m.data!r}; use radius_rule=fixed")
    if m.radius_rule == "price":
        check_radius_grid(k, m.radius_grid)
        for i, r in enumerate(m.radius_grid):
            try:
                check_rho(float(r), m.divergence, f"{k}.radius_grid[{i}]")
            except ValueError as err:
                raise ValueError(f"{k}.radius_grid[{i}]={r!r} is not a valid {m.divergence} radius: {err}") from None
        check_price_fraction(k, m.price_fraction)
        if m.price_episodes < 1:
            raise ValueError(f"{k}.price_episodes={m.price_episodes!r} must be >= 1")
    if m.radius_rule == "calibrated":
        check_calibration_delta(k, m.calibration_delta)
