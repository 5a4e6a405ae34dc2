"""Schema of the planners on the learned model (``algo.mvr_rfvi`` / ``algo.mvr_fvi``: CEM, actor-critic) and
their checks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List, Optional

from torchrl_dr.modules.mpc import CEM_DEFAULTS
from torchrl_dr.objectives.functional import rho_in_range
from torchrl_dr.pipeline.config.checks import (PLANNER_LABELS, check_calibration_delta, check_price_fraction, check_radius_grid,
                                              check_tag)

__all__ = ["CEMConfig", "ActorCriticConfig", "PlannerConfig", "validate_planners"]


@dataclass
class CEMConfig:
    """CEM over action sequences on the learned model, the robust V as terminal value.

    Attributes:
        horizon: H, planning horizon (steps).
        num_candidates: action sequences per CEM round.
        top_k: elites per round.
        iterations: CEM rounds per step.
        scenario_rho: ``None`` (rollouts on the nominal mean), or the radius in (0, 1] of a scenario
            MPC: each sequence is scored by its worst return over the ``"delta"`` model set (the
            predicted change rescaled by one of the 2 ds + 3 vertices of [1 - rho, 1 + rho]^ds,
            held along the rollout). An acting setting: it does not change what the planner fits.
    """

    horizon: int = CEM_DEFAULTS.horizon
    num_candidates: int = CEM_DEFAULTS.num_candidates
    top_k: int = CEM_DEFAULTS.top_k
    iterations: int = CEM_DEFAULTS.iterations
    scenario_rho: Optional[float] = None


@dataclass
class ActorCriticConfig:
    """Robust soft actor-critic on the learned model (the planner's ``actor_critic`` route).

    SAC (TorchRL's ``SACLoss``: tanh-Gaussian actor, twin critics, learned alpha) on transitions
    rolled on f_hat, with the critic target replaced by the planner's exact robust target over
    its K next-state atoms (:mod:`torchrl_dr.planners.actor_critic`).

    Attributes:
        hidden: hidden widths of actor and critics.
        num_envs: episodes rolled on f_hat side by side.
        updates: gradient updates in all.
        updates_per_round: updates after each model step of the ``num_envs`` episodes.
        batch_size: minibatch size.
        buffer_size: replay capacity (transitions).
        init_random_transitions: transitions with uniform actions before the actor acts.
        lr: Adam learning rate.
        tau: Polyak coefficient of the target critics.
        uniform_start_fraction: probability that an episode starts uniform over S instead of at s_0.
        floor_every: updates between re-estimates of m = min_S V (``tv_s``).
        log_every: updates between diagnostics rows (with a return on f_hat).
        checkpoint_every: updates between resumable checkpoints (0 = none; not part of the key).
        update_impl: ``sacloss`` (each fit through TorchRL's ``SACLoss``, the default: the published
            rows) or ``lean`` (the same maths as plain tensor code,
            :func:`~torchrl_dr.planners.actor_critic_stacked.fit_actor_critics_stacked`; the
            ``price`` rule's candidates are then trained stacked, in one stacked update; CPU only).
            Left out of the planner's key at ``sacloss``.
        history: actor and critics also see the previous action and the last state change
            (an adaptive policy with memory; not with ``target=tv_s``). Left out of the key when off.
        gain_randomization: each episode on f_hat holds one actuator gain c ~ U[1 - rho, 1 + rho] of
            the gain set (``target=gain``), and the critic target
            is the nominal one under that gain: domain randomisation over the set (with ``history``,
            a policy that infers the gain). Left out of the key when off.
    """

    hidden: List[int] = field(default_factory=lambda: [256, 256])
    num_envs: int = 16
    updates: int = 20000
    updates_per_round: int = 4
    batch_size: int = 256
    buffer_size: int = 1000000
    init_random_transitions: int = 2000
    lr: float = 3e-4
    tau: float = 0.005
    uniform_start_fraction: float = 0.0
    floor_every: int = 100
    log_every: int = 1000
    checkpoint_every: int = 2000
    update_impl: str = "sacloss"
    history: bool = False
    gain_randomization: bool = False


@dataclass
class PlannerConfig:
    """Robust fitted value iteration directly on the learned GP f_hat_n (MVR+RFVI / MVR+FVI).

    No offline data and no true-simulator query beyond MVR's (:mod:`torchrl_dr.planners`).

    Attributes:
        enabled: fit and evaluate this method.
        robust: the robust target (MVR+RFVI) or the nominal one (MVR+FVI).
        target: robust target: ``ksample`` (exact K-sample dual of ``divergence`` over
            N(mu_n, sigma^2 (+ beta^2 sigma_n^2))), ``tv_s`` (the TV set over S in closed form,
            (1 - rho) E[V] + rho min_S V), ``action`` (with probability rho the worst action of the
            set is taken), ``delta`` (the predicted change mu_n - s rescaled per dimension by the
            worst factor in [1 - rho, 1 + rho]) or ``gain`` (the action's effect
            mu_n(s, a) - mu_n(s, a_0) scaled by the worst actuator gain of {1, 1 + rho, 1 - rho});
            see :mod:`torchrl_dr.planners.fvi`.
        divergence: ``kl``, ``chi2`` or ``tv`` (``ksample`` target).
        rho: the radius rho (``radius_rule=fixed``).
        radius_rule: ``fixed``, ``calibrated`` (rho(s, a) from the GP posterior) or ``price``
            (the largest rho of ``radius_grid`` whose return on f_hat stays within
            ``price_fraction`` of the nominal planner's).
        radius_grid: candidate radii of the ``price`` rule.
        price_fraction: allowed relative loss of model return of the ``price`` rule.
        price_episodes: episodes on f_hat per candidate of the ``price`` rule.
        calibration_delta: delta of beta = Phi^-1(1 - delta / (2 d)) (``calibrated`` rule).
        gamma: discount gamma of the planner.
        num_samples: K next-state atoms per (s, a).
        epistemic_beta: beta of the epistemic widening sigma^2 + beta^2 sigma_n^2 (0 = off).
        value: ``grid`` (multilinear averager; low-dimensional states) or ``mlp``.
        grid_points: nodes per state dim (one value = all dims).
        mlp_hidden, mlp_epochs, mlp_lr, mlp_batch_size: the MLP value function and its fit.
        iterations: fitted value-iteration backups.
        states_per_iteration: M states per backup.
        policy_state_fraction: fraction of each backup's states visited by the current policy on f_hat
            (the rest uniform over S).
        policy_refresh_every: backups between re-rolling the visited states.
        policy_rollouts: episodes (from s_0, horizon H) rolled on f_hat per refresh.
        num_actions: action-grid points per action dim (the backup's max and the greedy route).
        route: ``greedy`` (robust one-step lookahead over the action grid), ``cem`` (CEM on f_hat
            with the robust V as terminal value) or ``actor_critic`` (robust SAC on f_hat: the
            value-iteration fields are then unused).
        cem: the CEM route's settings.
        actor_critic: the actor-critic route's settings (part of the key only on that route).
        floor_states: uniform states of S on which m = min_S V is estimated (``tv_s``).
        checkpoint_every: backups between resumable checkpoints (0 = none; not part of the key).
        tag: optional variant name: the CSV label becomes ``MVR+RFVI [tag]`` (so variants of one
            method, e.g. its radius rules, sit side by side in one results.csv).
    """

    enabled: bool = True
    robust: bool = True
    target: str = "ksample"
    divergence: str = "kl"
    rho: float = 0.1
    radius_rule: str = "fixed"
    radius_grid: List[float] = field(default_factory=lambda: [0.02, 0.05, 0.1, 0.2, 0.5])
    price_fraction: float = 0.2
    price_episodes: int = 16
    calibration_delta: float = 0.05
    gamma: float = 0.98
    num_samples: int = 16
    epistemic_beta: float = 0.0
    value: str = "grid"
    grid_points: List[int] = field(default_factory=lambda: [31])
    mlp_hidden: List[int] = field(default_factory=lambda: [256, 256])
    mlp_epochs: int = 5
    mlp_lr: float = 1e-3
    mlp_batch_size: int = 256
    iterations: int = 80
    states_per_iteration: int = 1000
    policy_state_fraction: float = 0.0
    policy_refresh_every: int = 10
    policy_rollouts: int = 64
    num_actions: int = 11
    route: str = "greedy"
    cem: CEMConfig = field(default_factory=CEMConfig)
    actor_critic: ActorCriticConfig = field(default_factory=ActorCriticConfig)
    floor_states: int = 4096
    checkpoint_every: int = 10
    tag: str = ""


def validate_planners(cfg: Any, choice: Any, positive: Any) -> None:
    """Range checks of ``algo.mvr_rfvi`` / ``algo.mvr_fvi`` (part of :func:`validate`)."""
    import math

    for key in PLANNER_LABELS:
        p = getattr(cfg.algo, key)
        k = f"algo.{key}"
        choice(f"{k}.target", p.target, "planner.target")
        choice(f"{k}.divergence", p.divergence, "method.divergence")
        choice(f"{k}.radius_rule", p.radius_rule, "planner.radius_rule")
        choice(f"{k}.value", p.value, "planner.value")
        choice(f"{k}.route", p.route, "planner.route")
        if not 0.0 < p.gamma < 1.0:
            raise ValueError(f"{k}.gamma={p.gamma!r} must be in (0, 1)")
        tv = p.target in ("tv_s", "action", "delta", "gain") or p.divergence == "tv"
        radii = [("rho", p.rho)] + [(f"radius_grid[{i}]", r) for i, r in enumerate(p.radius_grid)]
        for name, r in radii:
            if not rho_in_range(r, "tv" if tv else p.divergence):
                raise ValueError(f"{k}.{name}={r!r} must be in {'(0, 1]' if tv else '(0, inf)'} "
                                 f"for target={p.target!r}, divergence={p.divergence!r}")
        if p.robust and p.target in ("delta", "gain") and p.radius_rule == "calibrated":
            raise ValueError(f"{k}.radius_rule='calibrated' gives a divergence radius; target={p.target!r} scales the "
                             "model's predicted change and needs radius_rule='fixed' or 'price'")
        if p.robust and p.target == "action" and p.route == "actor_critic":
            raise ValueError(f"{k}.target='action' needs the Q of every action of the set; route='actor_critic' "
                             "supports targets ksample, tv_s, delta and gain (use route='greedy' or 'cem')")
        if p.radius_rule == "price":
            check_radius_grid(k, p.radius_grid)
        check_price_fraction(k, p.price_fraction)
        check_calibration_delta(k, p.calibration_delta)
        if not (math.isfinite(p.epistemic_beta) and p.epistemic_beta >= 0):
            raise ValueError(f"{k}.epistemic_beta={p.epistemic_beta!r} must be finite and >= 0")
        if p.epistemic_beta > 0 and not (p.robust and p.target == "ksample"):
            raise ValueError(f"{k}.epistemic_beta={p.epistemic_beta!r} widens the K-sample set only; it needs "
                             f"robust=true and target=ksample, got robust={p.robust}, target={p.target!r}")
        if not 0.0 <= p.policy_state_fraction <= 1.0:
            raise ValueError(f"{k}.policy_state_fraction={p.policy_state_fraction!r} must be in [0, 1]")
        if not p.mlp_lr > 0:
            raise ValueError(f"{k}.mlp_lr={p.mlp_lr!r} must be > 0")
        if len(p.grid_points) == 0 or min(p.grid_points) < 2:
            raise ValueError(f"{k}.grid_points={list(p.grid_points)} must hold node counts >= 2")
        if len(p.mlp_hidden) == 0 or min(p.mlp_hidden) < 1:
            raise ValueError(f"{k}.mlp_hidden={list(p.mlp_hidden)} must hold widths >= 1")
        if p.num_actions < 2:
            raise ValueError(f"{k}.num_actions={p.num_actions!r} must be >= 2")
        for name in ("price_episodes", "num_samples", "mlp_epochs", "mlp_batch_size", "iterations",
                     "states_per_iteration", "policy_refresh_every", "policy_rollouts", "floor_states"):
            positive(f"{k}.{name}", getattr(p, name))
        positive(f"{k}.checkpoint_every", p.checkpoint_every, allow_zero=True)
        for name in ("horizon", "num_candidates", "top_k", "iterations"):
            positive(f"{k}.cem.{name}", getattr(p.cem, name))
        check_tag(f"{k}.tag", p.tag)
        ac = p.actor_critic
        choice(f"{k}.actor_critic.update_impl", ac.update_impl, "planner.actor_critic.update_impl")
        if ac.update_impl == "lean" and "device" in cfg and str(cfg.device) != "cpu":
            raise ValueError(f"{k}.actor_critic.update_impl='lean' runs on the CPU only, got device={cfg.device!r}; "
                             "use update_impl=sacloss")
        for name in ("num_envs", "updates", "updates_per_round", "batch_size", "buffer_size", "floor_every",
                     "log_every"):
            positive(f"{k}.actor_critic.{name}", getattr(ac, name))
        for name in ("init_random_transitions", "checkpoint_every"):
            positive(f"{k}.actor_critic.{name}", getattr(ac, name), allow_zero=True)
        if len(ac.hidden) == 0 or min(ac.hidden) < 1:
            raise ValueError(f"{k}.actor_critic.hidden={list(ac.hidden)} must hold widths >= 1")
        if not (math.isfinite(ac.lr) and ac.lr > 0):
            raise ValueError(f"{k}.actor_critic.lr={ac.lr!r} must be > 0")
        if not 0.0 < ac.tau <= 1.0:
            raise ValueError(f"{k}.actor_critic.tau={ac.tau!r} must be in (0, 1]")
        if not 0.0 <= ac.uniform_start_fraction <= 1.0:
            raise ValueError(f"{k}.actor_critic.uniform_start_fraction={ac.uniform_start_fraction!r} must be in [0, 1]")
        if p.route == "actor_critic" and ac.gain_randomization:
            if not (p.robust and p.target == "gain"):
                raise ValueError(f"{k}.actor_critic.gain_randomization=true draws a gain of the gain set per episode; it "
                                 f"needs robust=true and target='gain', got robust={p.robust}, target={p.target!r}")
        if p.route == "actor_critic" and ac.history and p.robust and p.target == "tv_s":
            raise ValueError(f"{k}.actor_critic.history=true is not supported with target='tv_s' "
                             "(its floor min_S V is taken over states without a history)")
        if p.cem.scenario_rho is not None and not 0.0 < p.cem.scenario_rho <= 1.0:
            raise ValueError(f"{k}.cem.scenario_rho={p.cem.scenario_rho} must be null or lie in (0, 1]")
        if p.cem.top_k > p.cem.num_candidates:
            raise ValueError(f"{k}.cem.top_k={p.cem.top_k} must be <= cem.num_candidates={p.cem.num_candidates}")
