"""The artefact key of every pipeline stage, and how the key records of older versions map onto today's fields.

A stage's artefact lives under the hash of its key record (:mod:`torchrl_dr.pipeline.artefacts`), so
a record must hold exactly what decides the stage's result. When a setting is added, records made
before it existed lack it; today's records leave it out while it has the value those older records
implied, so their artefacts (and the published keys) stay valid. :data:`MIGRATIONS` lists every
such rule, one row per section of a record; the ``*_record`` functions apply it and the
``*_stage_key`` functions build each stage's whole record from them.

The planner's own settings record is :func:`torchrl_dr.planners.build.planner_key` (with
:func:`~torchrl_dr.planners.build.acting_key`): it sits beside the planner, which the pipeline
layer may import but which may not import the pipeline; its rows are listed here too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch

from torchrl_dr.pipeline.config.checks import METHOD_LABELS, PLANNER_LABELS
from torchrl_dr.planners.build import acting_key, planner_key

__all__ = ["LeftOut", "MIGRATIONS", "RADIUS_RULE_FIELDS", "left_out", "device_key", "dataset_key",
           "offline_method_key", "sac_key", "algo_key", "eval_key", "stacked_key", "planner_key", "acting_key",
           "mvr_stage_key", "behavior_model_stage_key", "baseline_true_stage_key", "dataset_stage_key",
           "offline_stage_key", "planner_stage_key", "evaluation_stage_key"]

#: the radius-rule fields of an offline method; left out of its artefact key under the ``fixed``
#: rule, so the keys (and artefacts) of runs made before the rules existed stay valid
RADIUS_RULE_FIELDS = ("radius_rule", "radius_grid", "price_fraction", "price_episodes", "calibration_delta")


@dataclass(frozen=True)
class LeftOut:
    """One rule of :data:`MIGRATIONS`: fields a section of a key record leaves out, and when.

    Attributes:
        section: the record section (``"behavior.dataset"``, ``"algo.<method>"``, ...).
        fields: the fields left out.
        when: in words, when they are left out (what older records implied, or why they never count).
        applies: ``applies(record)`` is True when the fields are left out of ``record``.
    """

    section: str
    fields: tuple[str, ...]
    when: str
    applies: Callable[[Mapping[str, Any]], bool]


def _always(_: Mapping[str, Any]) -> bool:
    return True


def _tv_floor_clip_unused(m: Mapping[str, Any]) -> bool:
    floor_used = m.get("robust", False) and int(m.get("k_samples", 0)) == 0 and m.get("tv_floor") == "state_sample"
    return not (floor_used and m.get("tv_floor_clip", False))


#: every rule by which a key record leaves a field out; older records lack these fields, and today's
#: records equal them whenever the rule applies. ``planner`` rows are implemented by
#: :func:`~torchrl_dr.planners.build.planner_key` / :func:`~torchrl_dr.planners.build.acting_key`.
MIGRATIONS: tuple[LeftOut, ...] = (
    LeftOut("device", ("device",), "the device is the CPU (keys made before the device setting)",
            lambda r: torch.device(r["device"]).type == "cpu"),
    LeftOut("model", ("mean_kernel",), "it is tiled (keys made before it existed)",
            lambda r: r.get("mean_kernel", "tiled") == "tiled"),
    LeftOut("behavior.dataset", ("model_std_scale",), "it is 1 (keys made before it existed)",
            lambda r: float(r.get("model_std_scale", 1.0)) == 1.0),
    LeftOut("algo.<method>", RADIUS_RULE_FIELDS, "radius_rule is fixed or absent (keys made before the rules)",
            lambda r: r.get("radius_rule", "fixed") == "fixed"),
    LeftOut("algo.<method>", ("tag",), "always (a label: the trained method does not depend on it)", _always),
    LeftOut("algo.<method>", ("tv_floor_clip",), "it is off, or the state-sample TV floor is not used", _tv_floor_clip_unused),
    LeftOut("algo.<method>", ("value_clip",), "it is off", lambda r: not r.get("value_clip", False)),
    LeftOut("algo.<method>", ("model_horizon",), "it is 1", lambda r: int(r.get("model_horizon", 1)) == 1),
    LeftOut("behavior.sac", ("model_steps", "true_steps", "checkpoint_every"),
            "always (the steps are the stage's own ``steps`` entry; checkpoints decide when files are written)", _always),
    LeftOut("behavior.sac", ("update_impl",), "it is sacloss (keys made before it existed)",
            lambda r: r.get("update_impl") == "sacloss"),
    LeftOut("algo", tuple(METHOD_LABELS) + tuple(PLANNER_LABELS),
            "always (each method and planner is its own stage with its own section)", _always),
    LeftOut("eval", ("protocol",), "it is paper_text (keys made before protocols)", lambda r: r.get("protocol") == "paper_text"),
    LeftOut("eval", ("start",), "it is empty", lambda r: r.get("start") == {}),
    LeftOut("eval", ("nominal",), "it is empty", lambda r: r.get("nominal") == {}),
    LeftOut("algo.<planner>", ("checkpoint_every", "tag"), "always (when checkpoints are written; a label)", _always),
    LeftOut("algo.<planner>", ("actor_critic",), "route is not actor_critic", lambda r: r.get("route") != "actor_critic"),
    LeftOut("algo.<planner>.cem", ("scenario_rho",), "always (how CEM acts, not what is fitted: the evaluation's "
            "acting entry)", _always),
    LeftOut("algo.<planner>.actor_critic", ("checkpoint_every",), "always", _always),
    LeftOut("algo.<planner>.actor_critic", ("update_impl",), "it is sacloss (the published keys at the default)",
            lambda r: r.get("update_impl") == "sacloss"),
    LeftOut("algo.<planner>.actor_critic", ("history",), "it is off", lambda r: not r.get("history")),
    LeftOut("algo.<planner>.actor_critic", ("gain_randomization",), "it is off", lambda r: not r.get("gain_randomization")),
    LeftOut("evaluation", ("acting",), "no planner sets an acting setting (cem.scenario_rho on the CEM route)",
            lambda r: not r.get("acting")),
)


def left_out(section: str, record: Mapping[str, Any]) -> set[str]:
    """The fields of ``record`` (a ``section`` of a key record) that :data:`MIGRATIONS` leaves out.

    Args:
        section: a :attr:`LeftOut.section` name.
        record: the section's settings as a plain mapping.

    Returns:
        The names to drop.

    Raises:
        ValueError: ``section`` has no rule in :data:`MIGRATIONS`.
    """
    rows = [r for r in MIGRATIONS if r.section == section]
    if not rows:
        raise ValueError(f"section={section!r} has no rule in MIGRATIONS; expected one of "
                         f"{sorted({r.section for r in MIGRATIONS})}")
    return {f for r in rows if r.applies(record) for f in r.fields}


def device_key(device: str | torch.device) -> dict[str, str]:
    """The device's entry in the artefact key of a stage that computes on it.

    Args:
        device: the ``device`` config value.

    Returns:
        ``{}`` for the CPU (CPU artefacts keep the keys, and so the hashes, they had before the
        ``device`` setting existed), else ``{"device": str(torch.device(device))}``.
    """
    dev = torch.device(device)
    return {} if "device" in left_out("device", {"device": dev}) else {"device": str(dev)}


def _drop(section: str, record: Mapping[str, Any]) -> dict[str, Any]:
    drop = left_out(section, record)
    return {k: v for k, v in record.items() if k not in drop}


def dataset_key(dataset: Mapping[str, Any]) -> dict[str, Any]:
    """The record of ``behavior.dataset`` that enters a dataset's artefact key.

    ``model_std_scale`` is left out at its default 1 (so the keys of datasets made before it existed
    stay valid).
    """
    return _drop("behavior.dataset", dataset)


def offline_method_key(method: Mapping[str, Any]) -> dict[str, Any]:
    """The record of an offline method's settings that enters its artefact key.

    Args:
        method: the ``algo.<method>`` settings as a plain mapping.

    Returns:
        The settings, without :data:`RADIUS_RULE_FIELDS` when ``radius_rule`` is ``fixed`` (or absent),
        without ``tv_floor_clip`` when it is off or has no effect, without ``value_clip`` when it is
        off, without ``model_horizon`` when it is 1, and without ``tag`` (a label).
    """
    return _drop("algo.<method>", method)


def sac_key(sac: Mapping[str, Any]) -> dict[str, Any]:
    """The record of ``behavior.sac`` shared by both SAC stages' keys (their steps are a separate entry)."""
    return _drop("behavior.sac", sac)


def algo_key(algo: Mapping[str, Any]) -> dict[str, Any]:
    """The record of ``algo``'s shared settings (no method or planner section) in an offline stage's key."""
    return _drop("algo", algo)


def eval_key(eval_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The record of ``eval`` that enters the evaluation's artefact key.

    ``protocol``, ``start`` and ``nominal`` are left out at their defaults (so the keys of
    evaluations made before they existed stay valid).
    """
    return _drop("eval", eval_cfg)


def stacked_key(key: Mapping[str, Any]) -> dict[str, Any]:
    """The content key of a stacked artefact: the sequential key marked ``"stacked": True``
    (equal to the sequential result to float rounding only, see :mod:`torchrl_dr.pipeline.stacking`)."""
    return {**key, "stacked": True}


def mvr_stage_key(env: Mapping[str, Any], seed: int, model: Mapping[str, Any], collector: Mapping[str, Any],
                  on_dev: Mapping[str, str]) -> dict[str, Any]:
    """The key of the ``mvr`` stage (the GP fitted on the MVR queries).

    ``model.mean_kernel`` is left out at ``tiled``; ``native`` enters here although MVR itself only
    uses the variance, because every stage that uses the learned model's mean hashes this key.
    """
    return {"env": env, "seed": seed, "model": _drop("model", model), "collector": collector, **on_dev}


def behavior_model_stage_key(mvr: str, sac: Mapping[str, Any], steps: int, seed: int,
                              on_dev: Mapping[str, str]) -> dict[str, Any]:
    """The key of the ``behavior_model`` stage (SAC on the learned model; ``mvr``: the MVR stage's key hash)."""
    return {"mvr": mvr, "sac": sac_key(sac), "steps": steps, "seed": seed, **on_dev}


def baseline_true_stage_key(env: Mapping[str, Any], seed: int, sac: Mapping[str, Any], steps: int,
                            on_dev: Mapping[str, str]) -> dict[str, Any]:
    """The key of the ``baseline_true`` stage (SAC on the true simulator)."""
    return {"env": env, "seed": seed, "sac": sac_key(sac), "steps": steps, **on_dev}


def dataset_stage_key(source: str, epsilon: float, k_samples: int, dataset: Mapping[str, Any], behavior: str,
                      upstream: str | None, env: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """The key of a ``dataset_<source>`` stage (``upstream``: the MVR hash for model data, else None)."""
    return {"source": source, "epsilon": epsilon, "k_samples": k_samples, "dataset": dataset_key(dataset),
            "behavior": behavior, "upstream": upstream, "env": env, "seed": seed}


def offline_stage_key(dataset: str, method: Mapping[str, Any], algo: Mapping[str, Any], seed: int,
                      on_dev: Mapping[str, str]) -> dict[str, Any]:
    """The key of an ``offline_<method>`` stage (``dataset``: its dataset's key hash)."""
    return {"dataset": dataset, "method": offline_method_key(method), "algo": algo_key(algo), "seed": seed, **on_dev}


def planner_stage_key(mvr: str, settings: Mapping[str, Any], seed: int, on_dev: Mapping[str, str]) -> dict[str, Any]:
    """The key of a planner stage (``mvr``: the MVR stage's key hash)."""
    return {"mvr": mvr, "planner": planner_key(settings), "seed": seed, **on_dev}


def evaluation_stage_key(methods: list[list[Any]], upstream: list[str], eval_cfg: Mapping[str, Any],
                         env: Mapping[str, Any], seed: int, on_dev: Mapping[str, str],
                         acting: Mapping[str, Any]) -> dict[str, Any]:
    """The key of the ``evaluation`` stage (``methods``: ``[label, queries]`` pairs; ``upstream``: the
    hashes of every artefact of the run; ``acting``: per planner, its :func:`acting_key`, if any)."""
    return {"methods": methods, "upstream": upstream, "eval": eval_key(eval_cfg), "env": env, "seed": seed, **on_dev,
            **({"acting": dict(acting)} if acting else {})}
