"""The radius rules (fixed / calibrated / price of robustness on f_hat) for RFQI on model data.

Two tiny pipeline runs (experiment=smoke, MVR+RFQI only) exercise the ``price`` and ``calibrated``
rules end to end; the rule itself, the config checks and the artefact keys are checked directly.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_dr.config import RADIUS_RULE_FIELDS, Config, MethodConfig, offline_method_key, validate_offline_targets
from torchrl_dr.pipeline import stages
from torchrl_dr.pipeline.runner import as_config
from torchrl_dr.pipeline.stages.common import as_record
from torchrl_dr.theory.radius import price_of_robustness

ROOT = Path(__file__).resolve().parent.parent
TINY = ["experiment=smoke", "eval.methods=[MVR+RFQI]", "eval.plot=false", "eval.episodes=1",
        "eval.perturbations.length.values=[1.0]", "num_threads=1"]


def _run(out: Path, *extra: str) -> Path:
    cmd = [sys.executable, "-m", "torchrl_dr.run", *TINY, f"hydra.run.dir={out}", *extra]
    proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def _artefact(run: Path, stage: str) -> Path:
    (path,) = [p for p in (run / "artefacts").iterdir() if p.name.rsplit("-", 1)[0] == stage]
    return path


# ---------------------------------------------------------------------------- the rule
def test_price_of_robustness_keeps_the_largest_radius_within_the_price() -> None:
    returns = {0.5: -130.0, 0.1: -110.0, 0.2: -119.0, 0.05: -101.0}
    # R(0) = -100, 20 %: threshold -120; 0.2 is the largest radius at or above it (0.5 is below)
    assert price_of_robustness(-100.0, returns, 0.2) == (0.2, -120.0)
    assert price_of_robustness(-100.0, returns, 0.3) == (0.5, -130.0)  # on the threshold counts
    assert price_of_robustness(100.0, {0.1: 85.0, 0.3: 70.0}, 0.2) == (0.1, 80.0)  # positive returns
    # no radius keeps the price: the smallest one
    assert price_of_robustness(-100.0, {0.3: -200.0, 0.1: -150.0}, 0.2) == (0.1, -120.0)
    with pytest.raises(ValueError, match="at least one candidate"):
        price_of_robustness(-1.0, {}, 0.2)
    with pytest.raises(ValueError, match="fraction must be finite and >= 0"):
        price_of_robustness(-1.0, {0.1: -1.0}, -0.1)
    with pytest.raises(ValueError, match="returns must be finite"):
        price_of_robustness(-1.0, {0.1: math.nan}, 0.2)


# ---------------------------------------------------------------------------- config and keys
@pytest.mark.parametrize("method, overrides, match", [
    ("mvr_rfqi", {"radius_rule": "largest"}, r"radius_rule='largest' is not valid"),
    ("rfqi", {"radius_rule": "price"}, r"algo.rfqi.radius_rule='price' needs a robust method on model data"),
    ("mvr_fqi", {"radius_rule": "calibrated"}, r"needs a robust method on model data .*robust=False"),
    ("mvr_rfqi", {"radius_rule": "price", "radius_grid": []}, r"algo.mvr_rfqi.radius_grid is empty"),
    ("mvr_rfqi", {"radius_rule": "price", "divergence": "tv", "k_samples": 0, "radius_grid": [0.1, 1.5]},
     r"radius_grid\[1\]=1.5 is not a valid tv radius"),
    ("mvr_rfqi", {"radius_rule": "price", "price_episodes": 0}, r"price_episodes=0 must be >= 1"),
    ("mvr_rfqi", {"radius_rule": "price", "price_fraction": -0.5}, r"price_fraction=-0.5 must be >= 0"),
    ("mvr_rfqi", {"radius_rule": "calibrated", "calibration_delta": 1.0}, r"calibration_delta=1.0 must be in \(0, 1\)"),
])
def test_bad_radius_rules_fail_before_any_work(method: str, overrides: dict, match: str) -> None:
    cfg = as_config(Config())
    for k, v in overrides.items():
        setattr(cfg.algo[method], k, v)
    with pytest.raises(ValueError, match=match):
        validate_offline_targets(cfg)  # called by validate(), before any stage runs


def test_fixed_rule_keeps_the_artefact_keys_of_earlier_versions() -> None:
    record = as_record(MethodConfig())
    assert set(RADIUS_RULE_FIELDS) <= set(record)
    key = offline_method_key(record)
    assert not set(RADIUS_RULE_FIELDS) & set(key)  # the key a run made before the rules existed
    # tag: a label, never in the key; value_clip, model_horizon: in the key only off their defaults (older keys)
    expected = {k: v for k, v in record.items() if k not in ("tag", "value_clip", "model_horizon")}
    assert offline_method_key({**record, "radius_rule": "price"}) == {**expected, "radius_rule": "price"}


def test_tag_is_a_label_only() -> None:
    """``algo.<method>.tag`` names the CSV rows and stays out of the artefact key; bad tags fail up front."""
    from torchrl_dr.config import validate

    record = as_record(MethodConfig())
    assert offline_method_key({**record, "tag": "price-0.1"}) == offline_method_key(record)
    assert "tag" not in offline_method_key(record)
    cfg = as_config(Config())
    cfg.algo.mvr_rfqi.tag = "a,b"
    with pytest.raises(ValueError, match=r"algo.mvr_rfqi.tag='a,b' must not contain commas, brackets or newlines"):
        validate(cfg)
    cfg = as_config(Config())
    cfg.algo.mvr_rfvi.tag = "x]"  # the planners' tags share the check
    with pytest.raises(ValueError, match=r"algo.mvr_rfvi.tag='x\]' must not contain commas, brackets or newlines"):
        validate(cfg)


def test_radius_rules_are_not_stacked() -> None:
    from torchrl_dr.pipeline.stacking import OfflineRequest, offline_stack_blocker

    cfg = as_config(Config())
    cfg.algo.mvr_rfqi.radius_rule = "price"
    req = OfflineRequest("mvr_rfqi", {}, None, stages.OfflineStageConfig.from_config(cfg, "mvr_rfqi", 0), "csv")
    assert "radius_rule=price" in offline_stack_blocker(req)


# ---------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def price_run(tmp_path_factory) -> Path:
    return _run(tmp_path_factory.mktemp("price") / "run", "algo.mvr_rfqi.radius_rule=price",
                "algo.mvr_rfqi.radius_grid=[0.5,0.1]", "algo.mvr_rfqi.price_episodes=3", "algo.mvr_rfqi.tag=price")


def test_tagged_method_rows_carry_the_tag(price_run: Path) -> None:
    import csv

    with open(price_run / "results.csv") as f:
        labels = {row["method"] for row in csv.DictReader(f)}
    assert "MVR+RFQI [price]" in labels and "MVR+RFQI" not in labels


def test_price_rule_chooses_by_its_model_returns_and_keeps_that_policy(price_run: Path) -> None:
    art = _artefact(price_run, "offline_mvr_rfqi")
    info = json.loads((art / "radius.json").read_text())
    assert set(info["model_returns"]) == {"0.1", "0.5"}
    returns = {float(k): v for k, v in info["model_returns"].items()}
    assert (info["rho"], info["threshold"]) == price_of_robustness(info["nominal_model_return"], returns, 0.2)
    assert json.loads((art / "meta.json").read_text())["radius"] == info
    spec = json.loads((art / "method.json").read_text())
    assert spec["method"]["rho"] == info["rho"] and spec["method"]["radius_rule"] == "price"
    for tag in ("nominal", "rho0.1", "rho0.5"):  # every candidate's own training logs
        assert (art / "logs" / f"price_{tag}").is_dir()
    # the stored policy is the chosen candidate's: rolled on the same f_hat env it gives its return
    cfg = json.loads(json.dumps(spec["env"]))
    model = stages.load_gp_model(_artefact(price_run, "mvr"), cfg)
    sim = stages.build_simulator(cfg)
    from omegaconf import OmegaConf

    seed = int(OmegaConf.load(price_run / "config.yaml").seed)
    env = stages.make_model_env(model, sim, "mean", stages.stage_seed(seed, "model_env", "radius"), 0, False, True)
    policy = stages.load_offline_policy(art, cfg)
    ret = stages.policy_model_return(policy, env, 3)
    assert ret == pytest.approx(returns[info["rho"]], rel=1e-6)


def test_price_rule_resume_retrains_no_candidate(price_run: Path, tmp_path: Path, monkeypatch) -> None:
    """A price-rule stage restarted on its work directory loads every finished candidate."""
    from omegaconf import OmegaConf

    from torchrl_dr.trainers import OfflineTrainer

    cfg = OmegaConf.merge(OmegaConf.structured(Config), OmegaConf.load(price_run / "config.yaml"))
    config = stages.OfflineStageConfig.from_config(cfg, "mvr_rfqi", 7)
    env_cfg = OmegaConf.to_container(cfg.env)
    mvr = _artefact(price_run, "mvr")
    factory = lambda: (stages.make_model_env(stages.load_gp_model(mvr, env_cfg), stages.build_simulator(env_cfg),
                                             "mean", 11, 0, False, True), None)
    stage = stages.offline_stage(_artefact(price_run, "dataset_model"), config, None, factory)
    (tmp_path / "a").mkdir()
    first = stage(tmp_path / "a", tmp_path / "work")
    calls = []
    monkeypatch.setattr(OfflineTrainer, "step", lambda self: calls.append(1) or (_ for _ in ()).throw(AssertionError))
    (tmp_path / "b").mkdir()
    again = stage(tmp_path / "b", tmp_path / "work")
    assert calls == [] and again["radius"] == first["radius"]
    assert first["updates"] == 3 * config.method.steps  # nominal + two radii


def test_calibrated_rule_trains_on_the_gp_posterior_radius_per_transition(tmp_path: Path) -> None:
    run = _run(tmp_path / "run", "algo.mvr_rfqi.radius_rule=calibrated", "algo.mvr_rfqi.k_samples=0",
               "algo.mvr_rfqi.divergence=tv")
    art = _artefact(run, "offline_mvr_rfqi")
    info = json.loads((art / "radius.json").read_text())
    spec = json.loads((art / "method.json").read_text())
    model = stages.load_gp_model(_artefact(run, "mvr"), spec["env"])
    from torchrl_dr.data import load_dataset
    from torchrl_dr.planners.build import calibrated_rho

    data = load_dataset(_artefact(run, "dataset_model")).storage.get(slice(None))
    rho = calibrated_rho(model, "tv", 0.05)(data["observation"].double(), data["action"].double())
    assert 0.0 < rho.min() and rho.max() <= 1.0
    assert info["rho_stats"]["max"] == pytest.approx(float(rho.max()), rel=1e-5)
    assert info["rho_stats"]["median"] == pytest.approx(float(rho.float().median()), rel=1e-5)
    assert info["rho_stats"]["min"] < info["rho_stats"]["max"]  # the radius varies with (s, a)
    loss = stages.build_loss(spec["method"], spec["algo"], spec["env"], int(spec["seed"]))
    assert loss.per_sample_rho and "rho" in loss.in_keys


@pytest.mark.parametrize("key", ["mvr_rfqi", "mvr_rfvi"])
def test_the_offline_methods_and_the_planners_share_the_radius_rule_checks(key):
    from omegaconf import OmegaConf

    from torchrl_dr.pipeline.config.checks import at_least, choice
    from torchrl_dr.pipeline.config.planner import validate_planners

    def check(cfg):  # the part of validate() that checks algo.<key>
        if key == "mvr_rfvi":
            validate_planners(cfg, choice, lambda k, v, allow_zero=False: at_least(k, v, 0 if allow_zero else 1))
        else:
            validate_offline_targets(cfg)

    check(OmegaConf.structured(Config))  # the defaults pass
    for change, message in ((dict(radius_rule="price", radius_grid=[]), f"algo.{key}.radius_grid is empty; the price rule"),
                            (dict(radius_rule="price", price_fraction=-0.5), f"algo.{key}.price_fraction=-0.5 must be >= 0"),
                            (dict(radius_rule="calibrated", calibration_delta=1.5),
                             f"algo.{key}.calibration_delta=1.5 must be in \\(0, 1\\)")):
        cfg = OmegaConf.structured(Config)
        for k, v in change.items():
            setattr(cfg.algo[key], k, v)
        with pytest.raises(ValueError, match=message):
            check(cfg)
