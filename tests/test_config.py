"""Config composition: every experiment composes against the structured schema; bad input fails."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ConfigKeyError, ValidationError

from torchrl_dr.config import METHOD_LABELS, Config, perturbation_configs, register_configs, validate
from torchrl_dr.pipeline.artefacts import config_hash

CONF = str(Path(__file__).resolve().parent.parent / "torchrl_dr" / "conf")
EXPERIMENTS = sorted(p.stem for p in (Path(CONF) / "experiment").glob("*.yaml"))

register_configs()


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=False)


def test_expected_experiments_exist():
    assert {"default", "smoke", "pendulum", "pendulum_action", "cartpole", "reacher"} <= set(EXPERIMENTS)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_and_validates(experiment):
    cfg = _compose([f"experiment={experiment}"])
    validate(cfg)
    assert cfg.name == experiment
    # typed: the composed config is an instance of the schema
    assert OmegaConf.get_type(cfg) is Config
    assert len(cfg.eval.perturbations) >= 1


def test_no_argument_run_is_the_default_experiment():
    cfg = _compose([])
    assert cfg.name == "default"


def test_paper_hyperparameters_reach_the_config():
    """Table 3 (top) of the appendix: Pendulum length perturbation."""
    cfg = _compose(["experiment=pendulum"])
    a = cfg.algo
    assert (a.mvr_rfqi.steps, a.mvr_rfqi.batch_size, a.mvr_rfqi.rho, a.mvr_rfqi.epsilon) == (5000, 100, 0.3, 0.5)
    assert (a.mvr_fqi.steps, a.mvr_fqi.batch_size) == (2000, 100)
    assert (a.rfqi.steps, a.rfqi.batch_size, a.rfqi.rho, a.rfqi.data) == (2000, 100, 0.9, "simulator")
    assert (a.fqi.steps, a.fqi.batch_size) == (5000, 500)
    assert cfg.collector.budget == 60
    assert (cfg.behavior.sac.model_steps, cfg.behavior.sac.true_steps) == (20000, 10000)
    assert cfg.behavior.dataset.num_transitions == 10**6
    cart = _compose(["experiment=cartpole"])
    assert cart.behavior.kind == "mpc" and cart.collector.budget == 150
    m = cart.behavior.mpc
    assert m.num_candidates * m.optim_steps * m.planning_horizon == 2250
    reacher = _compose(["experiment=reacher"])
    assert reacher.collector.budget == 2000
    fixed = {k: dict(p.fixed) for k, p in reacher.eval.perturbations.items()}
    assert {v["springref0"] for v in fixed.values()} == {50.0, 100.0}


def test_unknown_key_fails():
    with pytest.raises(ConfigCompositionException) as err:
        _compose(["experiment=smoke", "algo.mvr_rfqi.rhoo=0.3"])
    assert isinstance(err.value.__cause__, ConfigKeyError) or "rhoo" in str(err.value) + str(err.value.__cause__)


def test_wrong_type_fails():
    with pytest.raises(ConfigCompositionException) as err:
        _compose(["experiment=smoke", "collector.budget=lots"])
    assert isinstance(err.value.__cause__, ValidationError) or "budget" in str(err.value.__cause__)


@pytest.mark.parametrize(
    "override, message",
    [
        ("env.name=acrobot", "env.name"),
        ("algo.rfqi.divergence=hellinger", "algo.rfqi.divergence"),
        ("algo.rfqi.k_samples=4", "k_samples"),
        ("algo.fqi.epsilon=1.5", "epsilon"),
        ("algo.gamma=1.0", "gamma"),
        ("collector.budget=0", "collector.budget"),
        ("eval.policy_samples=0", "eval.policy_samples"),
        ("behavior.sac.checkpoint_every=0", "checkpoint_every"),
    ],
)
def test_validate_rejects_bad_values(override, message):
    cfg = _compose(["experiment=smoke", override])
    with pytest.raises(ValueError, match=message):
        validate(cfg)


def test_any_knob_can_be_swept_from_the_command_line():
    cfg = _compose(["experiment=smoke", "+eval.perturbations.mass={knob: m, values: [0.0, 0.5]}"])
    validate(cfg)
    typed = perturbation_configs(cfg)
    assert list(typed["mass"]["values"]) == [0.0, 0.5]
    assert typed["mass"].mode == "relative"  # schema default filled in


@pytest.mark.parametrize("entry", ["{knob: m, valuez: [0.0]}", "{knob: m, values: [zero]}"])
def test_bad_perturbation_entry_fails_validation(entry):
    cfg = _compose(["experiment=smoke", f"+eval.perturbations.mass={entry}"])
    with pytest.raises(ValueError, match="eval.perturbations.mass"):
        validate(cfg)


def test_all_methods_configured():
    cfg = _compose(["experiment=pendulum"])
    assert set(METHOD_LABELS) <= set(cfg.algo.keys())


def test_config_hash_is_order_independent_and_sensitive():
    a = {"x": 1, "y": [1.0, 2.5], "z": {"b": True, "a": None}}
    b = {"z": {"a": None, "b": True}, "y": [1, 2.5], "x": 1}
    assert config_hash(a) == config_hash(b)
    assert config_hash(a) != config_hash({**a, "x": 2})
    with pytest.raises(ValueError, match="cannot hash"):
        config_hash({"x": object()})


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_perturbation_grid_names_real_knobs(experiment):
    """Each experiment's evaluation grid builds its perturbed simulators (knob names, ranges)."""
    from torchrl_dr.eval.harness import Perturbation, evaluation_sims
    from torchrl_dr.pipeline.stages import build_simulator

    cfg = _compose([f"experiment={experiment}"])
    nominal = build_simulator(OmegaConf.to_container(cfg.env))
    for name, p in perturbation_configs(cfg).items():
        sims = evaluation_sims(nominal, Perturbation(name, p.knob, list(p["values"]), p.mode, dict(p.fixed)))
        assert len(sims) == len(p["values"])
        if p.knob != "random_action":
            knobs = [k.strip() for k in p.knob.split(",")]
            for value, sim, _ in sims:
                expected = value if p.mode == "absolute" else nominal.params[knobs[0]] * (1 + value)
                assert sim.params[knobs[0]] == pytest.approx(expected)
                for k, v in dict(p.fixed).items():
                    assert sim.params[k] == v


@pytest.mark.parametrize("backend", ["csv", "tensorboard", "wandb"])
def test_logger_group_composes(backend):
    import importlib.util

    cfg = _compose(["experiment=smoke", f"logger={backend}"])
    if backend == "wandb" and importlib.util.find_spec("wandb") is None:
        # not installed here: refused up front, naming the package
        with pytest.raises(ValueError, match="needs the wandb package"):
            validate(cfg)
    else:
        validate(cfg)
    assert cfg.logger.backend == backend
    assert _compose(["experiment=smoke"]).logger.backend == "csv"


def test_bad_logger_backend_fails_validation():
    cfg = _compose(["experiment=smoke", "logger.backend=mlflow"])
    with pytest.raises(ValueError, match="logger.backend='mlflow'"):
        validate(cfg)


def test_a_logger_backend_that_is_not_installed_fails_validation(monkeypatch):
    import importlib.util

    from omegaconf import OmegaConf

    from torchrl_dr.config import Config, validate

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    cfg = OmegaConf.structured(Config)
    cfg.logger.backend = "wandb"
    with pytest.raises(ValueError, match="logger.backend='wandb' needs the wandb package"):
        validate(cfg)


def test_model_std_scale_is_checked_and_kept_out_of_default_dataset_keys():
    from torchrl_dr.config import DatasetConfig, dataset_key
    from torchrl_dr.pipeline.stages.common import as_record

    record = as_record(DatasetConfig())
    assert "model_std_scale" in record and "model_std_scale" not in dataset_key(record)  # earlier keys stay valid
    assert dataset_key({**record, "model_std_scale": 2.0})["model_std_scale"] == 2.0
    with pytest.raises(ValueError, match=r"model_std_scale=2.0 scales sigma_n, which only enters with "
                                         r"behavior.dataset.include_model_std=true"):
        validate(_compose(["experiment=smoke", "behavior.dataset.model_std_scale=2.0"]))
    with pytest.raises(ValueError, match=r"model_std_scale=-1.0 must be finite and >= 0"):
        validate(_compose(["experiment=smoke", "behavior.dataset.include_model_std=true",
                           "behavior.dataset.model_std_scale=-1.0"]))
    validate(_compose(["experiment=smoke", "behavior.dataset.include_model_std=true", "behavior.dataset.model_std_scale=3.0"]))
