"""Each stage module plans its stage: the plans of a config are listed without running anything,
match what a real run stores, and each plan's upstream is what its key names."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_dr.config import Config, register_configs
from torchrl_dr.pipeline.artefacts import config_hash
from torchrl_dr.pipeline.runner import as_config, list_plans, run_pipeline
from torchrl_dr.pipeline.stages import PlannedArtefact

ROOT = Path(__file__).resolve().parent.parent
CONF = str(ROOT / "torchrl_dr" / "conf")
GOLDEN = Path(__file__).with_name("smoke_identity_golden.json")

register_configs()


def _smoke():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=smoke"], return_hydra_config=False)


def _names(plans) -> list[str]:
    return [f"{p.stage}-{config_hash(p.key)}" for p in plans]


def _check_upstream(plans) -> None:
    """Every upstream a plan holds is named by its key, is a plan listed before it, and vice versa."""
    listed = {}
    for plan in plans:
        for entry, art in plan.upstream.items():
            assert plan.key[entry] == art.key_hash, (plan.name, entry)
            assert art.path.name == f"{art.stage}-{art.key_hash}"
            assert art.path.name in listed, f"{plan.name}: upstream {art.path.name} is not a plan before it"
        for entry, value in plan.key.items():  # a key hash (not a CEM behaviour's "mpc:<settings>")
            if isinstance(value, str) and re.fullmatch("[0-9a-f]{12}", value):
                assert entry in plan.upstream, f"{plan.name}: key entry {entry} names no upstream"
        listed[f"{plan.stage}-{config_hash(plan.key)}"] = plan


def test_smoke_plans_are_the_artefacts_a_smoke_run_stores(tmp_path):
    """The golden file is what a real smoke run stores (tests/test_smoke_identity.py checks it)."""
    run_dir = tmp_path / "run"
    plans = list_plans(_smoke(), run_dir)
    assert not run_dir.exists(), "listing the plans wrote something"
    golden = json.loads(GOLDEN.read_text())
    stored = [n for n in golden["stages"] if not n.startswith("evaluation-")]
    assert sorted(_names(plans)) == stored
    for plan, name in zip(plans, _names(plans)):
        assert json.loads(json.dumps(plan.key)) == golden["keys"][name], name
    assert [p.stage for p in plans] == [
        "mvr", "behavior_model", "baseline_true", "dataset_model", "dataset_simulator", "offline_mvr_rfqi",
        "offline_mvr_fqi", "offline_rfqi", "offline_fqi", "planner_mvr_rfvi", "planner_mvr_fvi"]
    assert all(isinstance(a, PlannedArtefact) and a.path.parent == run_dir / "artefacts"
               for p in plans for a in p.upstream.values())
    _check_upstream(plans)
    stackable = {p.name: p.stackable.point for p in plans if p.stackable is not None}
    assert stackable == {"behavior_model": "sac", "baseline_true": "sac", "mvr_rfqi": "offline", "mvr_fqi": "offline",
                         "rfqi": "offline", "fqi": "offline", "mvr_rfvi": "planner", "mvr_fvi": "planner"}
    assert {p.name for p in plans if p.evaluated is not None} == {
        "mvr_rfqi", "mvr_fqi", "rfqi", "fqi", "mvr_rfvi", "mvr_fvi"}


def test_plans_follow_the_config(tmp_path):
    cfg = _smoke()
    cfg.eval.methods = ["MVR+FQI"]  # only what MVR+FQI needs: MVR, SAC on the model, its data, itself
    plans = list_plans(cfg, tmp_path)
    assert [p.name for p in plans] == ["mvr", "behavior_model", "dataset_model@0.5", "mvr_fqi"]
    mvr, sac, data, _ = (config_hash(p.key) for p in plans)
    assert {e: a.key_hash for e, a in plans[1].upstream.items()} == {"mvr": mvr}
    assert {e: a.key_hash for e, a in plans[2].upstream.items()} == {"behavior": sac, "upstream": mvr}
    assert {e: a.key_hash for e, a in plans[3].upstream.items()} == {"dataset": data}
    assert plans[0].upstream == {}
    cfg.artefact_dir = str(tmp_path / "elsewhere")
    assert {a.path.parent for p in list_plans(cfg, tmp_path) for a in p.upstream.values()} == {tmp_path / "elsewhere"}
    assert not (tmp_path / "elsewhere").exists()


def test_two_plans_of_one_name_are_refused(tmp_path, monkeypatch):
    from torchrl_dr.pipeline import runner

    twice = (runner.PLAN_STEPS[0], runner.PLAN_STEPS[0])  # the mvr plan planned twice
    monkeypatch.setattr(runner, "PLAN_STEPS", twice)
    with pytest.raises(ValueError, match="two plans of the run are named 'mvr'"):
        list_plans(_smoke(), tmp_path)


def test_listing_refuses_an_unknown_method_before_planning(tmp_path):
    cfg = _smoke()
    cfg.eval.methods = ["MVR+NOPE"]
    with pytest.raises(ValueError, match="MVR\\+NOPE"):
        list_plans(cfg, tmp_path)


def test_mpc_run_stores_its_listed_plans_then_the_evaluation_of_them(tmp_path):
    """A CEM-MPC run (no SAC: the datasets' behaviour is MPC's settings) stores the listed plans in
    their order, then the evaluation whose key names every one of them."""
    cfg = Config()
    cfg.name, cfg.progress = "plans_tiny", False
    cfg.env.name = "cartpole"
    cfg.collector.budget, cfg.collector.num_candidates = 10, 50
    cfg.behavior.kind = "mpc"
    cfg.behavior.mpc.num_candidates, cfg.behavior.mpc.planning_horizon = 4, 2
    cfg.behavior.mpc.top_k, cfg.behavior.mpc.optim_steps = 2, 1
    cfg.behavior.dataset.num_transitions, cfg.behavior.dataset.num_envs = 50, 2
    for name in ("mvr_rfqi", "mvr_fqi", "rfqi", "fqi"):
        m = getattr(cfg.algo, name)
        m.steps, m.batch_size, m.epsilon = 2, 8, 0.3
    cfg.algo.mvr_fqi.enabled = cfg.algo.fqi.enabled = cfg.algo.mvr_fvi.enabled = cfg.algo.mvr_rfvi.enabled = False
    cfg.eval.episodes = 1
    cfg = as_config(cfg)
    cfg.eval.perturbations = {"force_mag": {"knob": "force_mag", "values": [0.0]}}
    plans = list_plans(cfg, tmp_path)
    assert [p.name for p in plans] == ["mvr", "dataset_model@0.3", "dataset_simulator@0.3", "mvr_rfqi", "rfqi"]
    assert all(p.key["behavior"].startswith("mpc:") for p in plans if p.stage.startswith("dataset_"))
    _check_upstream(plans)
    run_pipeline(cfg, tmp_path, log=lambda _: None)
    stored = [e["artefact"] for e in json.loads((tmp_path / "timings.json").read_text())["stages"]]
    assert stored[:-1] == _names(plans) and stored[-1].startswith("evaluation-")
    evaluation = json.loads((tmp_path / "artefacts" / stored[-1] / "meta.json").read_text())["key"]
    assert evaluation["upstream"] == sorted(_names(plans))
    assert sorted(label for label, _ in evaluation["methods"]) == ["MPC", "MVR+RFQI", "RFQI", "zero-action"]


def test_an_untyped_config_such_as_a_loaded_config_yaml_is_read_as_the_schema(tmp_path):
    """``OmegaConf.load`` of a run's config.yaml is an untyped DictConfig: it plans what the composed one plans."""
    from omegaconf import OmegaConf

    composed = _smoke()
    (tmp_path / "config.yaml").write_text(OmegaConf.to_yaml(composed))
    loaded = OmegaConf.load(tmp_path / "config.yaml")
    assert OmegaConf.get_type(loaded) is dict and OmegaConf.get_type(as_config(loaded)) is Config
    assert as_config(composed) is composed
    assert _names(list_plans(loaded, tmp_path / "run")) == _names(list_plans(composed, tmp_path / "run"))
