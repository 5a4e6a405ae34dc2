"""Build, fit, save and reload a robust planner on a GP world model from plain settings.

Library code (no hydra): ``settings`` is a mapping with the fields of
:class:`torchrl_dr.config.PlannerConfig` (``algo.mvr_rfvi`` / ``algo.mvr_fvi`` in the pipeline).

The radius rho is chosen with no true-environment queries, by one of three rules
(``radius_rule``):

* ``fixed``: rho = ``settings["rho"]``.
* ``calibrated``: rho(s, a) from the GP posterior, :class:`~torchrl_dr.theory.radius.CalibratedRadius`
  with beta = :func:`~torchrl_dr.theory.radius.bayesian_beta` (``calibration_delta``): the set is
  large where the model is unsure and vanishes where it has data.
* ``price``: the "price of robustness" on f_hat: fit the planner with the nominal target (rho -> 0)
  and at each rho of ``radius_grid``; keep the largest rho whose return on the learned model
  (``price_episodes`` episodes from s_0) stays within ``price_fraction`` of the nominal one:
  R(rho) >= R(0) - price_fraction * |R(0)|.

The policy route (``route``) is the greedy robust one-step lookahead (``greedy``), CEM on the
model with the robust V as terminal value (``cem``), or a robust soft actor-critic trained on the
model with the same robust target over K atoms (``actor_critic``,
:class:`~torchrl_dr.planners.actor_critic.RobustActorCritic`; no value iteration is run).

Device: a planner runs where its GP lives (``model.to(device)`` first): :func:`make_planner`,
:func:`fit_planner` and :func:`load_planner` build the value function, the targets, the
actor-critic and the acting policy on ``model.device``, while every random draw comes from a CPU
generator (the same numbers on every device). :func:`save_planner` writes CPU tensors only, so a
planner fitted on CUDA reloads on a CPU-only machine (with a CPU GP), and vice versa.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from torchrl_dr.checkpointing import load_tensors
from torchrl_dr.planners.fvi import RobustFittedValueIteration
from torchrl_dr.planners.gp_planner import planner_from_gp
from torchrl_dr.planners.policies import ModelCEMPolicy, RobustGreedyPolicy
from torchrl_dr.planners.values import GridValueFunction, MLPValueFunction
from torchrl_dr.theory.radius import RADIUS_RULES, choose_radius
from torchrl_dr.seeds import stage_seed as _seed  # the pipeline's per-stage seed rule: one home

__all__ = ["RADIUS_RULES", "ROUTES", "VALUES", "planner_key", "make_planner", "make_policy", "fit_planner", "save_planner",
           "load_planner", "calibrated_rho", "stack_blocker", "fit_planners_stacked"]

ROUTES = ("greedy", "cem", "actor_critic")
VALUES = ("grid", "mlp")
#: smallest per-(s, a) calibrated radius: where sigma_n underflows to 0 the set is numerically a point
_MIN_RHO = 1e-9


def _value_fn(sim: Any, settings: Mapping[str, Any], seed: int):
    lo, hi = sim.state_bounds
    if settings["value"] == "grid":
        pts = list(settings["grid_points"])
        if len(pts) == 1:
            pts = pts * sim.state_dim
        if len(pts) != sim.state_dim:
            raise ValueError(f"grid_points={pts} must name 1 or {sim.state_dim} (state_dim) node counts")
        return GridValueFunction(lo, hi, pts, periodic_dims=sim.angle_dims)
    return MLPValueFunction(lo, hi, angle_dims=sim.angle_dims, hidden=list(settings["mlp_hidden"]),
                            epochs=int(settings["mlp_epochs"]), batch_size=int(settings["mlp_batch_size"]),
                            lr=float(settings["mlp_lr"]), seed=_seed(seed, "value"))


def calibrated_rho(model: Any, divergence: str, delta: float) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """rho(s, a) of :class:`~torchrl_dr.theory.radius.CalibratedRadius` at beta = bayesian_beta(delta)."""
    from torchrl_dr.theory.radius import CalibratedRadius, bayesian_beta

    radius = CalibratedRadius(model, bayesian_beta(float(delta), model.state_dim), divergence)

    def rho(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        r = radius(s, a).to(torch.float64).clamp_min(_MIN_RHO)
        return r.clamp_max(1.0) if divergence == "tv" else r

    return rho


def planner_key(settings: Mapping[str, Any]) -> dict[str, Any]:
    """The settings that decide what a planner fits (its artefact key).

    ``checkpoint_every`` and ``tag`` decide when checkpoints are written and how the method is
    labelled, and ``cem.scenario_rho`` how the CEM route acts (:func:`acting_key`), not what is
    fitted; the ``actor_critic`` settings count only on that route (so the keys of the greedy and
    CEM routes do not depend on them).
    """
    key = {k: v for k, v in settings.items() if k not in ("checkpoint_every", "tag", "actor_critic")}
    if "cem" in key and "scenario_rho" in key["cem"]:  # how the CEM acts, not what is fitted
        key["cem"] = {k: v for k, v in key["cem"].items() if k != "scenario_rho"}
    if settings["route"] == "actor_critic":
        key["actor_critic"] = {k: v for k, v in settings["actor_critic"].items() if k != "checkpoint_every"
                               and not (k == "update_impl" and v == "sacloss")  # the published keys at the default
                               and not (k in ("history", "gain_randomization") and not v)}
    return key


def acting_key(settings: Mapping[str, Any]) -> dict[str, Any]:
    """The acting settings that :func:`planner_key` leaves out but that change the policy.

    Empty unless set (so the evaluation keys of earlier runs do not change); the pipeline adds it
    to the evaluation stage's key, so changing only how the planner acts reruns the evaluation.
    """
    cem = settings.get("cem") or {}
    if settings.get("route") == "cem" and cem.get("scenario_rho") is not None:
        return {"cem.scenario_rho": float(cem["scenario_rho"])}
    return {}


def make_planner(model: Any, sim: Any, settings: Mapping[str, Any], seed: int,
                 rho: float | None = None) -> RobustFittedValueIteration:
    """The (unfitted) planner of ``settings`` on the GP ``model`` for ``sim``'s task.

    Args:
        model: the GP world model (:class:`~torchrl_dr.models.GPDynamicsModel`).
        sim: the simulator (reward, boxes, s_0, horizon; never queried).
        settings: the planner's settings (``PlannerConfig`` fields).
        seed: seed of the value function's initialisation and the floor sample.
        rho: the radius to use (default: per ``radius_rule``: ``rho`` or the calibrated rho(s, a)).

    Returns:
        The planner, on the model's device.
    """
    robust = bool(settings["robust"])
    target = settings["target"] if robust else "nominal"
    divergence = settings["divergence"]
    if rho is None:
        if robust and settings["radius_rule"] == "calibrated":
            if target in ("delta", "gain"):
                raise ValueError(f"radius_rule='calibrated' gives a divergence radius; target={target!r} needs "
                                 "radius_rule='fixed' or 'price'")
            rho_arg: Any = calibrated_rho(model, "tv" if target in ("tv_s", "action") else divergence,
                                          float(settings["calibration_delta"]))
        else:
            rho_arg = float(settings["rho"])
    else:
        rho_arg = float(rho)
    return planner_from_gp(
        model, sim, _value_fn(sim, settings, seed), num_actions=int(settings["num_actions"]),
        gamma=float(settings["gamma"]), divergence=divergence, rho=rho_arg, target=target,
        num_samples=int(settings["num_samples"]), epistemic_beta=float(settings["epistemic_beta"]),
        floor_states=int(settings["floor_states"]), floor_seed=_seed(seed, "floor"),
        policy_state_fraction=float(settings["policy_state_fraction"]),
        policy_refresh_every=int(settings["policy_refresh_every"]),
        policy_rollouts=int(settings["policy_rollouts"]),
    )


def make_policy(planner: RobustFittedValueIteration, settings: Mapping[str, Any], seed: int) -> nn.Module:
    """The acting policy of the fitted planner (``route``: greedy lookahead or CEM with terminal V)."""
    if settings["route"] == "greedy":
        return RobustGreedyPolicy(planner, seed=_seed(seed, "act"))
    if settings["route"] == "actor_critic":
        if planner.actor_critic is None:
            raise ValueError("route=actor_critic needs a planner fitted (or loaded) by fit_planner / load_planner")
        return planner.actor_critic.policy()
    cem = settings["cem"]
    return ModelCEMPolicy(planner, horizon=int(cem["horizon"]), num_candidates=int(cem["num_candidates"]),
                          top_k=int(cem["top_k"]), iterations=int(cem["iterations"]), seed=_seed(seed, "act"),
                          scenario_rho=None if cem.get("scenario_rho") is None else float(cem["scenario_rho"]))


def _actor_critic(planner: RobustFittedValueIteration, settings: Mapping[str, Any], seed: int, tag: str):
    from torchrl_dr.planners.actor_critic import RobustActorCritic

    ac = settings["actor_critic"]
    return RobustActorCritic(
        planner, hidden=list(ac["hidden"]), num_envs=int(ac["num_envs"]), updates=int(ac["updates"]),
        updates_per_round=int(ac["updates_per_round"]), batch_size=int(ac["batch_size"]),
        buffer_size=int(ac["buffer_size"]), init_random_transitions=int(ac["init_random_transitions"]),
        lr=float(ac["lr"]), tau=float(ac["tau"]), uniform_start_fraction=float(ac["uniform_start_fraction"]),
        floor_states=int(settings["floor_states"]), floor_every=int(ac["floor_every"]),
        log_every=int(ac["log_every"]), eval_episodes=int(settings["price_episodes"]), seed=_seed(seed, "ac", tag),
        history=bool(ac.get("history", False)),
        # the price rule's reference planner (rho -> 0, the nominal target) runs without the gain draws
        gain_randomization=bool(ac.get("gain_randomization", False)) and planner.target == "gain")


def _model_return(planner: RobustFittedValueIteration, sim: Any, settings: Mapping[str, Any], seed: int) -> float:
    policy = make_policy(planner, settings, seed)
    init = sim.sample_initial_state(int(settings["price_episodes"]),
                                    generator=torch.Generator().manual_seed(_seed(seed, "price_s0")))
    _, ret = planner.rollout(policy, init, int(sim.horizon))
    return float(ret.mean())


def fit_planner(model: Any, sim: Any, settings: Mapping[str, Any], seed: int, work_dir: Path | str | None = None,
                log: Callable[[str], None] | None = None) -> tuple[RobustFittedValueIteration, dict[str, Any]]:
    """Fits the planner of ``settings`` (choosing the radius by its rule); resumable.

    Args:
        model: the GP world model; the fit runs on its device.
        sim: the simulator (never queried).
        settings: the planner's settings.
        seed: seed of every random draw of the fit.
        work_dir: directory for per-fit checkpoints (None: no checkpoints; they hold CPU tensors).
        log: optional line logger.

    Returns:
        ``(planner, info)``; ``info`` holds the chosen radius, the fit diagnostics and, for the
        ``price`` rule, the model return of every candidate radius.
    """
    work = Path(work_dir) if work_dir is not None else None
    if work is not None:
        work.mkdir(parents=True, exist_ok=True)
    ac_cfg = settings.get("actor_critic") or {}
    lean = settings["route"] == "actor_critic" and ac_cfg.get("update_impl", "sacloss") == "lean"

    def fit_actor_critics(tags: list[str], planners: list[RobustFittedValueIteration]) -> list[Any]:
        """The actor-critics of ``planners``, fitted one by one (SACLoss) or stacked (lean)."""
        acs = [_actor_critic(p, settings, seed, tag) for p, tag in zip(planners, tags)]
        every = int(ac_cfg["checkpoint_every"])
        if lean:  # one stacked training per group of equal shapes (delta's atoms differ from the nominal's)
            from torchrl_dr.planners.actor_critic_stacked import fit_actor_critics_stacked, stack_signature

            groups: dict[str, list[int]] = {}
            for i, ac in enumerate(acs):
                groups.setdefault(json.dumps(stack_signature(ac), sort_keys=True, default=str), []).append(i)
            hists = [None] * len(acs)
            for members in groups.values():
                name = f"ac_{'+'.join(tags[i] for i in members)}_lean.pt"
                out = fit_actor_critics_stacked([acs[i] for i in members], checkpoint_every=every, log=log,
                                                checkpoint_path=None if work is None else work / name)
                for i, h in zip(members, out):
                    hists[i] = h
        else:
            hists = [ac.fit(checkpoint_path=None if work is None else work / f"ac_{tag}.pt",
                            checkpoint_every=every, log=log) for ac, tag in zip(acs, tags)]
        for p, ac, hist, tag in zip(planners, acs, hists, tags):
            p.actor_critic = ac
            if log is not None:
                log(f"planner {tag} (actor-critic{', lean' if lean else ''}): {hist.seconds:.1f} s, "
                    f"return on f_hat {hist.model_return[-1]:.2f}")
        return hists

    def fit_one(tag: str, rho: float | None, robust: bool) -> tuple[RobustFittedValueIteration, Any]:
        s = dict(settings, robust=robust)
        planner = make_planner(model, sim, s, seed, rho=rho)
        if settings["route"] == "actor_critic":
            return planner, fit_actor_critics([tag], [planner])[0]
        hist = planner.fit(int(settings["iterations"]), int(settings["states_per_iteration"]),
                           torch.Generator().manual_seed(_seed(seed, "fit", tag)),
                           checkpoint_path=None if work is None else work / f"fit_{tag}.pt",
                           checkpoint_every=int(settings["checkpoint_every"]))
        if log is not None:
            log(f"planner {tag}: {hist.seconds:.1f} s, final mean target {hist.mean_value[-1]:.3f}")
        return planner, hist

    info: dict[str, Any] = {"radius_rule": settings["radius_rule"] if settings["robust"] else "none"}
    if not settings["robust"] or settings["radius_rule"] in ("fixed", "calibrated"):
        planner, hist = fit_one("main", None, bool(settings["robust"]))
        info["rho"] = float(settings["rho"]) if settings["robust"] and settings["radius_rule"] == "fixed" else None
    else:  # price of robustness on f_hat: the largest rho within the price (or, if none is, the smallest)
        grid = sorted(float(r) for r in settings["radius_grid"])
        if lean:  # the nominal fit and every candidate radius in one stacked training, then their returns
            planners = [make_planner(model, sim, dict(settings, robust=False), seed)]
            planners += [make_planner(model, sim, dict(settings, robust=True), seed, rho=rho) for rho in grid]
            hists = fit_actor_critics(["nominal"] + [f"rho{rho!r}" for rho in grid], planners)
            pre = {rho: (p, h) for rho, p, h in zip(grid, planners[1:], hists[1:])}

            def fit_nominal() -> float:
                return _model_return(planners[0], sim, settings, seed)

            def fit_candidate(rho: float) -> tuple[tuple[RobustFittedValueIteration, Any], float]:
                return pre[rho], _model_return(pre[rho][0], sim, settings, seed)
        else:
            def fit_nominal() -> float:
                return _model_return(fit_one("nominal", None, False)[0], sim, settings, seed)

            def fit_candidate(rho: float) -> tuple[tuple[RobustFittedValueIteration, Any], float]:
                fitted = fit_one(f"rho{rho!r}", rho, True)
                return fitted, _model_return(fitted[0], sim, settings, seed)
        choice = choose_radius("price", radius_grid=grid, price_fraction=float(settings["price_fraction"]),
                               fit_nominal=fit_nominal, fit_candidate=fit_candidate)
        planner, hist = choice.fitted
        info.update(rho=choice.rho, nominal_model_return=choice.nominal_return,
                    model_returns={repr(k): v for k, v in choice.returns.items()}, threshold=choice.threshold)
    return planner, _fit_info(info, hist)


def _fit_info(info: dict[str, Any], hist: Any) -> dict[str, Any]:
    info.update(fit_seconds=hist.seconds, final_mean_target=hist.mean_value[-1],
                final_max_change=hist.max_change[-1],
                projected_fraction=(sum(hist.projected_fraction) / len(hist.projected_fraction)))
    return info


def stack_blocker(settings: Mapping[str, Any], device: str | torch.device = "cpu") -> str | None:
    """Why the planner of ``settings`` cannot be fitted by :func:`fit_planners_stacked` (None: it can)."""
    if settings["route"] != "actor_critic":
        return f"route={settings['route']} (only the actor-critic route trains networks to stack)"
    if settings["robust"] and settings["radius_rule"] == "price":
        return "radius_rule=price (its candidates are stacked within the run with actor_critic.update_impl=lean)"
    if torch.device(device).type != "cpu":
        return f"device={device} (the stacked actor-critic runs on the CPU)"
    return None


def fit_planners_stacked(models: Sequence[Any], sims: Sequence[Any], settings: Sequence[Mapping[str, Any]],
                         seeds: Sequence[int], checkpoint_path: Path | str | None = None,
                         log: Callable[[str], None] | None = None) -> list[tuple[RobustFittedValueIteration, dict[str, Any]]]:
    """Fits S actor-critic planners (fixed or calibrated radius) in one stacked training.

    Run s is what ``fit_planner(models[s], sims[s], settings[s], seeds[s])`` fits, with the lean
    maths (:func:`~torchrl_dr.planners.actor_critic_stacked.fit_actor_critics_stacked`): the same
    random numbers, equal to float rounding on short fits and in distribution in general. The runs
    may differ in the model, the seed, rho and gamma, not in the schedule or the shapes.

    Args:
        models, sims, settings, seeds: per run, as for :func:`fit_planner`.
        checkpoint_path: the stacked training's resumable checkpoint (None: none).
        log: optional line logger.

    Returns:
        Per run, ``(planner, info)`` as :func:`fit_planner` returns them (``fit_seconds``: the
        run's share of the stacked training).

    Raises:
        ValueError: lists of different lengths, a run :func:`stack_blocker` refuses, or runs that
            cannot share one stacked training.
    """
    from torchrl_dr.planners.actor_critic_stacked import fit_actor_critics_stacked

    if not (len(models) == len(sims) == len(settings) == len(seeds)) or not models:
        raise ValueError(f"need one model, simulator, settings and seed per run, got {len(models)}, {len(sims)}, "
                         f"{len(settings)} and {len(seeds)}")
    for s, (m, st) in enumerate(zip(models, settings)):
        why = stack_blocker(st, getattr(m, "device", "cpu"))
        if why is not None:
            raise ValueError(f"run {s} cannot be stacked: {why}")
    planners = [make_planner(m, sim, st, seed) for m, sim, st, seed in zip(models, sims, settings, seeds)]
    acs = [_actor_critic(p, st, seed, "main") for p, st, seed in zip(planners, settings, seeds)]
    hists = fit_actor_critics_stacked(acs, checkpoint_path=checkpoint_path,
                                      checkpoint_every=int(settings[0]["actor_critic"]["checkpoint_every"]), log=log)
    out = []
    for p, ac, hist, st in zip(planners, acs, hists, settings):
        p.actor_critic = ac
        robust = bool(st["robust"])
        info = {"radius_rule": st["radius_rule"] if robust else "none",
                "rho": float(st["rho"]) if robust and st["radius_rule"] == "fixed" else None}
        out.append((p, _fit_info(info, hist)))
    return out


def save_planner(planner: RobustFittedValueIteration, info: Mapping[str, Any], out_dir: Path | str) -> None:
    """Writes ``planner.pt`` (CPU tensors only: device-free) and ``planner.json`` (the chosen radius and diagnostics)."""
    out = Path(out_dir)
    state = planner.state_dict()
    if getattr(planner, "actor_critic", None) is not None:
        state["actor_critic"] = planner.actor_critic.state_dict()
    torch.save(state, out / "planner.pt")
    (out / "planner.json").write_text(json.dumps(dict(info), indent=2, sort_keys=True))


def load_planner(model: Any, sim: Any, settings: Mapping[str, Any], seed: int,
                 out_dir: Path | str) -> tuple[RobustFittedValueIteration, nn.Module]:
    """Rebuilds a planner saved by :func:`save_planner` and its acting policy (identical actions).

    The planner and the policy are rebuilt on the model's device, whatever device fitted them.
    """
    out = Path(out_dir)
    info = json.loads((out / "planner.json").read_text())
    rho = info.get("rho")
    use_rho = rho if settings["robust"] and settings["radius_rule"] == "price" else None
    planner = make_planner(model, sim, settings, seed, rho=use_rho)
    state = load_tensors(out / "planner.pt", what="planner artefact")
    planner.load_state_dict(state)
    if settings["route"] == "actor_critic":
        if "actor_critic" not in state:
            raise ValueError(f"{out / 'planner.pt'} holds no actor-critic state, but route=actor_critic")
        planner.actor_critic = _actor_critic(planner, settings, seed, "main")  # its networks are then loaded
        planner.actor_critic.load_state_dict(state["actor_critic"])
    return planner, make_policy(planner, settings, seed)

