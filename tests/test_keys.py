"""The artefact keys' one home (torchrl_dr.pipeline.keys): the migration table drives every record."""

from __future__ import annotations

import dataclasses

import pytest
from omegaconf import OmegaConf

from torchrl_dr.pipeline import keys
from torchrl_dr.pipeline.config import Config, DatasetConfig, EvalConfig, MethodConfig, PlannerConfig, SACConfig


def _plain(node):
    return OmegaConf.to_container(OmegaConf.structured(node), resolve=True)


def test_defaults_leave_out_every_field_older_records_lacked():
    method = _plain(MethodConfig(robust=True, data="model"))
    rec = keys.offline_method_key(method)
    assert not set(keys.RADIUS_RULE_FIELDS) & set(rec)
    assert not {"tag", "value_clip", "model_horizon"} & set(rec) and rec["tv_floor_clip"] is True  # the floor is used
    assert "tv_floor_clip" not in keys.offline_method_key(dict(method, tv_floor="batch"))
    assert "model_std_scale" not in keys.dataset_key(_plain(DatasetConfig()))
    assert not {"protocol", "start", "nominal"} & set(keys.eval_key(_plain(EvalConfig())))
    assert not {"model_steps", "true_steps", "checkpoint_every", "update_impl"} & set(keys.sac_key(_plain(SACConfig())))
    assert keys.device_key("cpu") == {} and keys.device_key("cuda:1") == {"device": "cuda:1"}


def test_a_setting_off_its_old_value_enters_the_record():
    method = _plain(MethodConfig(robust=True, data="model", radius_rule="price", model_horizon=1, value_clip=True))
    rec = keys.offline_method_key(method)
    assert set(keys.RADIUS_RULE_FIELDS) <= set(rec) and rec["value_clip"] is True and "tag" not in rec
    assert keys.dataset_key(_plain(DatasetConfig(model_std_scale=2.0)))["model_std_scale"] == 2.0
    assert keys.eval_key(_plain(EvalConfig(protocol="paper_code")))["protocol"] == "paper_code"
    assert keys.sac_key(_plain(SACConfig(update_impl="lean")))["update_impl"] == "lean"


def test_the_planner_key_agrees_with_the_table():
    settings = _plain(PlannerConfig(route="actor_critic"))
    rec = keys.planner_key(settings)
    assert not keys.left_out("algo.<planner>", settings) & set(rec)
    ac = settings["actor_critic"]
    assert set(rec["actor_critic"]) == set(ac) - keys.left_out("algo.<planner>.actor_critic", ac)
    assert set(rec["cem"]) == set(settings["cem"]) - keys.left_out("algo.<planner>.cem", settings["cem"])
    greedy = _plain(PlannerConfig(route="greedy"))
    assert "actor_critic" in keys.left_out("algo.<planner>", greedy) and "actor_critic" not in keys.planner_key(greedy)


def test_stage_keys_of_the_default_config():
    cfg = OmegaConf.structured(Config)
    env = _plain(cfg.env)
    mvr = keys.mvr_stage_key(env, 0, _plain(cfg.model), _plain(cfg.collector), {})
    assert list(mvr) == ["env", "seed", "model", "collector"]
    off = keys.offline_stage_key("h", _plain(cfg.algo.rfqi), _plain(cfg.algo), 3, {"device": "cuda:0"})
    assert list(off) == ["dataset", "method", "algo", "seed", "device"]
    assert not {f.name for f in dataclasses.fields(type(Config().algo)) if f.name in ("rfqi", "mvr_rfvi")} & set(off["algo"])
    ev = keys.evaluation_stage_key([["FQI", 0]], ["a"], _plain(cfg.eval), env, 0, {}, {})
    assert "acting" not in ev and keys.evaluation_stage_key([], [], _plain(cfg.eval), env, 0, {}, {"p": 1})["acting"] == {"p": 1}
    assert keys.stacked_key({"a": 1}) == {"a": 1, "stacked": True}


def test_an_unknown_section_is_refused():
    with pytest.raises(ValueError, match="section='nope' has no rule"):
        keys.left_out("nope", {})


def test_one_seed_rule_for_the_stages_and_the_planners():
    from torchrl_dr.pipeline.stages import stage_seed
    from torchrl_dr.planners import build
    from torchrl_dr.seeds import stage_seed as leaf

    assert stage_seed is leaf and build._seed is leaf
    # the derivation every published artefact was made with (sha256 of the JSON [seed, *parts])
    import hashlib
    import json

    expected = int.from_bytes(hashlib.sha256(json.dumps([3, "planner", "mvr_rfvi"]).encode()).digest()[:4], "little")
    assert leaf(3, "planner", "mvr_rfvi") == expected & 0x7FFFFFFF


def test_sac_and_cem_defaults_have_one_home():
    import inspect

    from torchrl_dr.modules.mpc import CEM_DEFAULTS, MPCPolicy
    from torchrl_dr.pipeline.config import CEMConfig, MPCConfig
    from torchrl_dr.planners.policies import ModelCEMPolicy
    from torchrl_dr.trainers.sac import SAC_DEFAULTS, UPDATE_IMPLS, SACSettings, train_sac
    from torchrl_dr.trainers.sac_stacked import train_sac_stacked

    sac = SACConfig()
    assert SAC_DEFAULTS == SACSettings()
    for f in dataclasses.fields(SAC_DEFAULTS):
        want = getattr(SAC_DEFAULTS, f.name)
        assert getattr(sac, f.name) == (list(want) if f.name == "hidden" else want), f.name
    assert SACSettings.of(sac) == SAC_DEFAULTS  # the config's SAC fields are the settings' fields
    for trainer in (train_sac, train_sac_stacked):  # both trainers take the one settings object
        assert inspect.signature(trainer).parameters["settings"].default is SAC_DEFAULTS, trainer.__name__
    # the stacked trainer has the lean update only
    assert sac.update_impl == inspect.signature(train_sac).parameters["update_impl"].default == UPDATE_IMPLS[0]
    mpc, cem = MPCConfig(), CEMConfig()
    assert (mpc.planning_horizon, mpc.num_candidates, mpc.top_k, mpc.optim_steps) == (
        cem.horizon, cem.num_candidates, cem.top_k, cem.iterations) == (
        CEM_DEFAULTS.horizon, CEM_DEFAULTS.num_candidates, CEM_DEFAULTS.top_k, CEM_DEFAULTS.iterations)
    assert inspect.signature(MPCPolicy).parameters["planning_horizon"].default == CEM_DEFAULTS.horizon
    assert inspect.signature(ModelCEMPolicy).parameters["iterations"].default == CEM_DEFAULTS.iterations
