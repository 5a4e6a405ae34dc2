"""Today's labels of rows evaluated before the recommended planner routes became the defaults.

The plain ``MVR+RFVI`` / ``MVR+FVI`` rows of ``experiment=cartpole`` and ``experiment=reacher``
are the routes the report recommends (``conf/algo/<env>.yaml``). Rows evaluated earlier under those
plain labels came from the former default routes (CEM on Cartpole, the greedy lookahead on Reacher,
:data:`launch.FORMER_PLANNER_ROUTES`); they now carry that route's name as a tag. A run's own
``config.yaml`` says which route its plain rows are, so the rule needs no list of runs:
:func:`merge` applies it to every run it merges and ``report.py`` to every archived run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import yaml

from launch import FORMER_PLANNER_ROUTES

#: config key -> plain row label of the planners
PLANNER_LABELS = {"mvr_rfvi": "MVR+RFVI", "mvr_fvi": "MVR+FVI"}
#: per env, the tagged labels of the presets whose settings are now the default (the same planner
#: keys, checked by tests/test_experiments.py): their rows are today's plain rows
NOW_DEFAULT = {env: {"MVR+FVI [actor-critic-40k-history]": "MVR+FVI",
                     "MVR+RFVI [actor-critic-40k-gain-dr-history]": "MVR+RFVI"} for env in FORMER_PLANNER_ROUTES}


def former_route_labels(config: Mapping[str, Any]) -> dict[str, str]:
    """``{plain label: today's label}`` for the planner rows of a run with this ``config.yaml``.

    A planner whose tag is empty and whose route is its experiment's former default route gets
    ``<label> [<route>]``; every other label is unchanged (and absent from the result).
    """
    env = (config.get("env") or {}).get("name")
    if env not in FORMER_PLANNER_ROUTES:
        return {}
    tag, planners = FORMER_PLANNER_ROUTES[env]
    algo = config.get("algo") or {}
    out = {}
    for key, label in PLANNER_LABELS.items():
        p = algo.get(key) or {}
        if not p.get("tag") and p.get("route") == planners[key]["route"]:
            out[label] = f"{label} [{tag}]"
    return out


def relabel(rows: list[dict], config: Mapping[str, Any]) -> list[dict]:
    """``rows`` (the results rows of one run) with today's labels.

    Args:
        rows: results rows (``method`` and ``env`` columns).
        config: the run's ``config.yaml`` (:func:`former_route_labels`).

    Returns:
        The rows, plain planner rows of a former default route tagged with it and the rows of
        :data:`NOW_DEFAULT` plain.
    """
    mapping = former_route_labels(config)
    out = []
    for r in rows:
        method = mapping.get(r["method"], NOW_DEFAULT.get(r.get("env"), {}).get(r["method"], r["method"]))
        out.append(r if method == r["method"] else {**r, "method": method})
    return out


def run_config(run: Path) -> dict[str, Any]:
    """The ``config.yaml`` of a run directory (``{}`` if it has none)."""
    path = Path(run) / "config.yaml"
    return yaml.safe_load(path.read_text()) if path.exists() else {}
