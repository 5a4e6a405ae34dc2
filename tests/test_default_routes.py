"""The recommended planner routes are the defaults of experiment=cartpole / reacher, and every preset
run with the former default routes keeps its planner keys (the rows relabelled, not recomputed)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import shlex
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_dr.config import register_configs
from torchrl_dr.planners.build import acting_key, planner_key

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))
import labels  # noqa: E402
import launch  # noqa: E402

register_configs()
PLANNERS = {"MVR+RFVI": "mvr_rfvi", "MVR+FVI": "mvr_fvi"}

#: the planner keys (a digest of planner_key + acting_key) before the defaults changed, as the
#: published runs were trained: the former default routes' plain rows, and the tagged presets whose
#: settings are the defaults now
KEYS_BEFORE = {
    "planners_cartpole": {"MVR+FVI [cem]": "3463f6c33afb", "MVR+RFVI [cem]": "ff356f62dd0a"},
    "planners_reacher": {"MVR+FVI [greedy]": "fe8ab3a04251", "MVR+RFVI [greedy]": "29ef47158ac6"},
    "history_cartpole_ac40k": {"MVR+FVI": "c09c34e929d8"},
    "rfvi_gain_dr_cartpole_ac40k": {"MVR+RFVI": "2ab653d70368"},
    "history_reacher_ac40k": {"MVR+FVI": "ca123eead62b"},
    "rfvi_gain_dr_reacher_ac40k": {"MVR+RFVI": "561f66d24d46"},
    "planners_cartpole_ac40k": {"MVR+FVI [actor-critic-40k]": "0412ebb13f3a"},
    "rfvi_gain_dr_markov_cartpole_ac40k": {"MVR+RFVI [actor-critic-40k-gain-dr]": "0c44d12e6e66"},
    "rfvi_delta_cartpole": {"MVR+RFVI [delta-0.1]": "3585c97f9534"},
    "planners_reacher_ac40k": {"MVR+FVI [actor-critic-40k]": "fe7e3095d2ef"},
    "cartpole_paper": {"MVR+FVI [cem]": "3463f6c33afb", "MVR+RFVI [cem]": "ff356f62dd0a"},
}


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def _planner_rows(cfg) -> dict[str, str]:
    """label -> digest of the planner key, for the planners the config evaluates."""
    wanted = {m.split(" [")[0] for m in cfg.eval.methods} if len(cfg.eval.methods) else set(PLANNERS)
    out = {}
    for label, key in PLANNERS.items():
        p = OmegaConf.to_container(cfg.algo[key], resolve=True)
        if p["enabled"] and label in wanted:
            record = json.dumps([planner_key(p), acting_key(p)], sort_keys=True)
            out[label + (f" [{p['tag']}]" if p["tag"] else "")] = hashlib.sha256(record.encode()).hexdigest()[:12]
    return out


def _preset_overrides(name: str) -> list[str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        launch.main([name, "--dry-run"])
    args = shlex.split(next(line for line in buf.getvalue().splitlines() if line.strip()))  # the first seed
    args = args[args.index("torchrl_dr.run") + 1:]
    return [a for a in args if a != "-m" and not a.startswith("hydra.") and not a.startswith("seed=")]


@pytest.mark.parametrize("name", sorted(KEYS_BEFORE))
def test_presets_keep_their_planner_keys_under_todays_labels(name):
    assert _planner_rows(_compose(_preset_overrides(name))) == KEYS_BEFORE[name]


@pytest.mark.parametrize("env, fvi, rfvi", [("cartpole", "history_cartpole_ac40k", "rfvi_gain_dr_cartpole_ac40k"),
                                            ("reacher", "history_reacher_ac40k", "rfvi_gain_dr_reacher_ac40k")])
def test_the_plain_rows_of_the_experiment_are_the_recommended_routes(env, fvi, rfvi):
    rows = _planner_rows(_compose([f"experiment={env}"]))
    assert rows == {"MVR+FVI": KEYS_BEFORE[fvi]["MVR+FVI"], "MVR+RFVI": KEYS_BEFORE[rfvi]["MVR+RFVI"]}
    cfg = _compose([f"experiment={env}"])
    assert cfg.algo.mvr_rfvi.route == cfg.algo.mvr_fvi.route == "actor_critic"
    assert cfg.algo.mvr_rfvi.actor_critic.history and cfg.algo.mvr_rfvi.actor_critic.gain_randomization
    assert cfg.algo.mvr_rfvi.target == "gain" and not cfg.algo.mvr_fvi.actor_critic.gain_randomization


def test_pendulum_keeps_its_default_route():
    assert launch.former_route("pendulum", []) == []
    assert _compose(["experiment=pendulum"]).algo.mvr_fvi.route == "greedy"


def test_former_route_overrides_only_the_planners_a_preset_evaluates():
    only_fvi = launch.former_route("cartpole", ["eval.methods=[MVR+FVI,SAC]"])
    assert only_fvi and all(o.startswith("algo.mvr_fvi.") for o in only_fvi) and "algo.mvr_fvi.tag=cem" in only_fvi
    assert launch.former_route("cartpole", ["eval.methods=[FQI]"]) == []
    both = launch.former_route("reacher")
    assert "algo.mvr_rfvi.route=greedy" in both and "algo.mvr_fvi.tag=greedy" in both


def _config(env: str, route: str, tag: str = "") -> dict:
    p = {"route": route, "tag": tag}
    return {"env": {"name": env}, "algo": {"mvr_rfvi": dict(p), "mvr_fvi": dict(p)}}


def test_rows_of_runs_before_the_change_get_todays_labels():
    rows = [{"method": m, "env": "cartpole"} for m in
            ("MVR+FVI", "MVR+RFVI", "MVR+FVI [actor-critic-40k-history]", "MVR+RFVI [actor-critic-40k-gain-dr-history]",
             "MVR+FVI [cem-200]", "FQI")]
    old_run = labels.relabel(rows, _config("cartpole", "cem"))
    assert [r["method"] for r in old_run] == ["MVR+FVI [cem]", "MVR+RFVI [cem]", "MVR+FVI", "MVR+RFVI",
                                              "MVR+FVI [cem-200]", "FQI"]
    # a run made with today's defaults: its plain rows are already today's
    assert [r["method"] for r in labels.relabel(rows[:2], _config("cartpole", "actor_critic"))] == ["MVR+FVI",
                                                                                                  "MVR+RFVI"]
    # a tagged planner on the former route keeps its own tag; Pendulum rows are never relabelled
    assert labels.relabel(rows[:1], _config("cartpole", "cem", "delta-0.1"))[0]["method"] == "MVR+FVI"
    pend = [{"method": "MVR+FVI", "env": "pendulum"}]
    assert labels.relabel(pend, _config("pendulum", "greedy")) == pend
    reacher = labels.relabel([{"method": "MVR+RFVI", "env": "reacher"}], _config("reacher", "greedy"))
    assert reacher[0]["method"] == "MVR+RFVI [greedy]"
