"""What each method of a run cost: its stages' wall and CPU seconds, peak memory and true queries.

A run's ``timings.json`` lists its stages (``mvr``, ``behavior_model``, ``dataset_model``,
``offline_mvr_rfqi``, ``planner_mvr_fvi``, ...); a method's result depends on some of them
(:func:`method_stages`). A stage that a run found finished (``skipped``) was computed by an earlier
run, and its entry reports the cost that run recorded in the artefact's ``meta.json``
(:class:`~torchrl_dr.pipeline.artefacts.ArtefactStore`); :func:`method_costs` counts each stage at
that cost, or at the entry of the run that computed it where one is given. A stage resumed after
a kill costs the sum of its attempts; where earlier attempts left no cost record
(``uncounted_attempts``) its cost is a lower bound.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from torchrl_dr.pipeline.config import METHOD_LABELS, PLANNER_LABELS

__all__ = ["method_stages", "method_costs", "cost_is_known"]

_OFFLINE = {label: key for key, label in METHOD_LABELS.items()}
_PLANNERS = {label: key for key, label in PLANNER_LABELS.items()}


def cost_is_known(entry: Mapping[str, Any]) -> bool:
    """Whether a stage entry records its whole cost: its CPU time, and no attempt without a record."""
    return "cpu_s" in entry and not entry.get("uncounted_attempts")


def method_stages(label: str) -> tuple[str, ...]:
    """The stages a method's result depends on (a ``[tag]`` does not change them).

    Offline methods on model data (MVR+RFQI / MVR+FQI): ``mvr``, ``behavior_model``,
    ``dataset_model`` and their own ``offline_<key>``; on true data (RFQI / FQI): ``baseline_true``,
    ``dataset_simulator`` and ``offline_<key>``; planners: ``mvr`` and ``planner_<key>``; SAC:
    ``baseline_true``; MPC and zero-action: none (MPC's cost is its planning queries while acting).
    """
    base = label.split(" [")[0]
    if base in _PLANNERS:
        return "mvr", f"planner_{_PLANNERS[base]}"
    if base in _OFFLINE:
        key = _OFFLINE[base]
        data = ("mvr", "behavior_model", "dataset_model") if base.startswith("MVR+") else (
            "baseline_true", "dataset_simulator")
        return (*data, f"offline_{key}")
    return ("baseline_true",) if base == "SAC" else ()


def method_costs(stages: Iterable[Mapping[str, Any]], rows: Iterable[Mapping[str, Any]],
                 computed: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """Per method of a run: the summed wall / CPU seconds and the peak RSS of its stages.

    Args:
        stages: the run's ``timings.json`` ``stages`` entries (``stage``, ``artefact``, ``wall_s``,
            ``cpu_s``, ``peak_rss_mb``, ``skipped``).
        rows: the run's ``results.csv`` rows (``method``, ``queries``).
        computed: artefact -> the entry of the run that computed it (preferred over a skipped entry's
            own record); None: the entries' own records.

    Returns:
        ``label -> {"stages", "wall_s", "cpu_s", "peak_rss_mb", "true_queries", "lower_bound",
        "per_stage"}`` (``per_stage``: each stage's own wall / CPU seconds and peak RSS);
        ``lower_bound`` is true where a stage's entry records no CPU time (logs written before
        ``cpu_s`` was recorded) or attempts whose cost is unknown (``uncounted_attempts``).
    """
    stages = list(stages)
    known = {e["artefact"]: e for e in stages if e.get("artefact")}
    known.update({a: e for a, e in (computed or {}).items() if a in known})
    own = {e["artefact"]: e for e in stages if not e.get("skipped") and e.get("artefact")}
    known.update(own)
    queries: dict[str, int] = {}
    for r in rows:
        queries[r["method"]] = max(queries.get(r["method"], 0), int(r["queries"]))
    out = {}
    for label in sorted(queries):
        want = method_stages(label)
        used = [e for e in stages if e.get("stage") in want and e.get("artefact")]
        entries = [known[e["artefact"]] for e in used]
        out[label] = {
            "stages": sorted({e["stage"] for e in used}),
            "wall_s": round(math.fsum(float(e.get("wall_s", 0.0)) for e in entries), 2),
            "cpu_s": round(math.fsum(float(e.get("cpu_s", 0.0)) for e in entries), 2),
            "peak_rss_mb": round(max((float(e.get("peak_rss_mb") or 0.0) for e in entries), default=0.0), 1),
            "true_queries": queries[label],
            "lower_bound": not all(cost_is_known(e) for e in entries),
            "per_stage": {e["stage"]: {"wall_s": round(float(k.get("wall_s", 0.0)), 2),
                                       "cpu_s": round(float(k.get("cpu_s", 0.0)), 2),
                                       "peak_rss_mb": round(float(k.get("peak_rss_mb") or 0.0), 1)}
                          for e, k in zip(used, entries)},
        }
    return out
