"""Schema of the ``algo`` group (the offline methods, the planners and the settings they share) and its checks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict

from torchrl_dr.pipeline.config.checks import METHOD_LABELS, VALID_CHOICES, at_least, in_range, positive
from torchrl_dr.pipeline.config.methods import MethodConfig, validate_radius_rule
from torchrl_dr.pipeline.config.planner import PlannerConfig

__all__ = ["AlgoConfig", "validate_algo_sizes", "validate_offline_targets"]


@dataclass
class AlgoConfig:
    """The four offline methods and the settings they share.

    Attributes:
        mvr_rfqi, mvr_fqi, rfqi, fqi: per-method settings of the offline methods.
        mvr_rfvi, mvr_fvi: the planners on the learned model (robust / nominal target).
        gamma: discount gamma.
        lr: Adam learning rate.
        tau: Polyak coefficient of target networks (``target_update: soft``).
        target_update: ``soft`` (Polyak ``tau`` every update: about N tau backups in N updates) or
            ``hard`` (copy every ``target_update_period`` updates: N / M backups). Default: the
            appendix's Polyak 0.005, chosen by the offline-chain study on 3 seeds (lab notes):
            against hard copies every 200 updates (the same 10 backups in 2000 updates) MVR+FQI
            ties at nominal (mean -582 vs -579) and is better on the grid and the large lengths
            on all three seeds; 4x more backups was much worse. The presets ``+target=appendix``
            and ``+target=hard200`` (``conf/target/``) pin either schedule.
        target_update_period: M, updates between hard target copies.
        angle_features: every network (critics, dual network, BCQ VAE and actor) sees each angle
            of the state (``sim.angle_dims``) as (cos theta, sin theta): no seam in Q at +-pi.
        log_every: updates between CSV log rows of the trainer.
        checkpoint_every: updates between trainer checkpoints (0 = only at the end); they live in
            the stage's work directory, so an interrupted training resumes.
        loss_kwargs: extra keyword arguments passed to the loss constructors.
    """

    mvr_rfqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="model", robust=True, steps=5000, batch_size=100, rho=0.3)
    )
    mvr_fqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="model", robust=False, steps=2000, batch_size=100)
    )
    rfqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="simulator", robust=True, steps=2000, batch_size=100, rho=0.9)
    )
    fqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="simulator", robust=False, steps=5000, batch_size=500)
    )
    mvr_rfvi: PlannerConfig = field(default_factory=PlannerConfig)
    mvr_fvi: PlannerConfig = field(default_factory=lambda: PlannerConfig(robust=False))
    gamma: float = 0.99
    lr: float = 1e-3
    tau: float = 0.005
    target_update: str = "soft"
    target_update_period: int = 200
    angle_features: bool = True
    log_every: int = 100
    checkpoint_every: int = 1000
    loss_kwargs: Dict[str, Any] = field(default_factory=dict)


def validate_algo_sizes(cfg: Any) -> None:
    """The shared discount, learning rate, Polyak coefficient and logging / checkpoint periods."""
    algo = cfg.algo
    in_range("algo.gamma", algo.gamma, 0.0, 1.0, True, True)
    positive("algo.lr", algo.lr)
    in_range("algo.tau", algo.tau, 0.0, 1.0, True, False)
    at_least("algo.log_every", algo.log_every, 0)
    at_least("algo.checkpoint_every", algo.checkpoint_every, 0)


def validate_offline_targets(cfg: Any) -> None:
    """Checks the offline losses' target settings (TV target and floor, target-network schedule).

    Args:
        cfg: a composed :class:`Config`.

    Raises:
        ValueError: naming the key, its value and what was expected; ``tv_target=closed_form`` on
            stochastic single-sample data (where it is optimistic: use ``dual_clamped``).
    """
    algo = cfg.algo
    if algo.target_update not in VALID_CHOICES["algo.target_update"]:
        raise ValueError(
            f"algo.target_update={algo.target_update!r} is not valid; expected one of {VALID_CHOICES['algo.target_update']}"
        )
    if algo.target_update == "soft" and not 0.0 < algo.tau <= 1.0:
        raise ValueError(f"algo.tau={algo.tau!r} must be in (0, 1]")
    if algo.target_update_period < 1:
        raise ValueError(f"algo.target_update_period={algo.target_update_period!r} must be >= 1")
    for key in METHOD_LABELS:
        m = getattr(algo, key)
        for field_name, kind in (("tv_target", "method.tv_target"), ("tv_floor", "method.tv_floor")):
            value = getattr(m, field_name)
            if value not in VALID_CHOICES[kind]:
                raise ValueError(f"algo.{key}.{field_name}={value!r} is not valid; expected one of {VALID_CHOICES[kind]}")
        if not 0.0 <= m.tv_floor_quantile < 1.0:
            raise ValueError(f"algo.{key}.tv_floor_quantile={m.tv_floor_quantile!r} must be in [0, 1)")
        if m.tv_floor_states < 1 or m.tv_floor_every < 1:
            raise ValueError(
                f"algo.{key}.tv_floor_states={m.tv_floor_states!r} and tv_floor_every={m.tv_floor_every!r} must be >= 1"
            )
        validate_radius_rule(f"algo.{key}", m)
        if isinstance(m.model_horizon, bool) or int(m.model_horizon) != m.model_horizon or m.model_horizon < 1:
            raise ValueError(f"algo.{key}.model_horizon={m.model_horizon!r} must be an integer >= 1")
        if m.model_horizon > 1 and (m.robust or m.data != "model" or m.k_samples > 0):
            raise ValueError(
                f"algo.{key}.model_horizon={m.model_horizon} expands the non-robust single-sample backup through "
                f"f_hat's mean: it needs robust=false, data=model and k_samples=0, got robust={m.robust}, "
                f"data={m.data!r}, k_samples={m.k_samples}")
        if m.num_target_actions_per_sample is not None and m.num_target_actions_per_sample < 1:
            raise ValueError(
                f"algo.{key}.num_target_actions_per_sample={m.num_target_actions_per_sample!r} must be >= 1 (or null)"
            )
        single_tv = m.robust and m.k_samples == 0 and m.divergence == "tv"
        stochastic = (cfg.env.noise_std > 0) if m.data == "simulator" else (cfg.behavior.dataset.model_mode == "sample")
        if single_tv and m.tv_target == "closed_form" and stochastic and m.enabled:
            raise ValueError(
                f"algo.{key}.tv_target='closed_form' is exact only on deterministic data, but the {m.data} data "
                f"are stochastic (env.noise_std={cfg.env.noise_std}, behavior.dataset.model_mode="
                f"{cfg.behavior.dataset.model_mode!r}); use tv_target=dual_clamped"
            )
