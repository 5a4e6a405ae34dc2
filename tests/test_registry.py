"""The registry is the one home of systems, divergences and methods; old names are views of it."""

from __future__ import annotations

import math
import statistics

import gymnasium as gym
import pytest

from torchrl_dr import registry
from torchrl_dr.eval.stats import mean_se, sort_methods


@pytest.mark.parametrize("name", registry.system_names())
def test_system_entry_matches_its_simulator(name):
    from torchrl_dr.envs import SIMULATORS, make_simulator, register_gym_envs

    register_gym_envs()
    system = registry.system(name)
    sim = make_simulator(name)
    assert SIMULATORS[name] is system.simulator_cls is type(sim)
    assert sim.name == name
    assert (sim.state_dim, sim.action_dim) == (system.state_dim, system.action_dim)
    assert tuple(sim.angle_dims) == system.angle_dims
    hp = system.gp_hyperparams
    assert len(hp["lengthscales"]) == system.state_dim
    assert all(len(row) == system.state_dim + system.action_dim for row in hp["lengthscales"])
    assert len(hp["signal_std"]) == system.state_dim
    assert gym.spec(system.gym_id).max_episode_steps == system.horizon == sim.horizon


def test_paper_budgets_and_settings_come_from_the_registry():
    from torchrl_dr.theory.settings import PAPER_SETTINGS

    assert {n: s.budget for n, s in registry.SYSTEMS.items()} == {"pendulum": 60, "cartpole": 150, "reacher": 2000}
    for name, setting in PAPER_SETTINGS.items():
        assert (setting.state_dim, setting.action_dim, setting.budget) == (
            registry.SYSTEMS[name].state_dim, registry.SYSTEMS[name].action_dim, registry.SYSTEMS[name].budget)


def test_unknown_names_fail_with_the_registered_ones():
    from torchrl_dr.envs import make_simulator

    with pytest.raises(ValueError, match="unknown simulator 'acrobot'.*pendulum"):
        make_simulator("acrobot")
    with pytest.raises(ValueError, match="unknown method 'PPO'"):
        registry.method("PPO")
    with pytest.raises(ValueError, match="divergence must be one of"):
        registry.check_divergence("hellinger")
    with pytest.raises(ValueError, match="behavior.kind='ppo'"):
        registry.online_label("ppo")


def test_old_public_names_are_views_of_the_registry():
    from torchrl_dr.config import METHOD_LABELS, VALID_CHOICES
    from torchrl_dr.envs import GYM_IDS
    from torchrl_dr.eval.report import METHOD_ORDER
    from torchrl_dr.objectives import functional
    from torchrl_dr.theory import bounds

    assert METHOD_LABELS == {"mvr_rfqi": "MVR+RFQI", "mvr_fqi": "MVR+FQI", "rfqi": "RFQI", "fqi": "FQI"}
    assert VALID_CHOICES["env.name"] == registry.system_names()
    assert VALID_CHOICES["method.divergence"] == list(registry.DIVERGENCES)
    # the divergences have one home, the registry: the losses and the bounds read it, export it not
    assert functional.DIVERGENCES is bounds.DIVERGENCES is registry.DIVERGENCES
    assert "DIVERGENCES" not in functional.__all__ and "DIVERGENCES" not in bounds.__all__
    assert GYM_IDS == registry.GYM_IDS
    assert list(METHOD_ORDER) == registry.method_order()


def test_method_order_and_lookup():
    assert registry.method_order() == ["MVR+RFVI", "MVR+FVI", "MVR+RFQI", "MVR+FQI", "SAC", "MPC", "RFQI", "FQI",
                                       "zero-action"]
    assert sort_methods(["FQI", "custom", "SAC", "MVR+RFQI", "RFQI"]) == ["MVR+RFQI", "SAC", "RFQI", "FQI", "custom"]
    m = registry.method("mvr_rfqi")
    assert (m.label, m.data, m.robust, m.kind) == ("MVR+RFQI", "model", True, "offline")
    assert registry.method("RFQI").data == "simulator"


def test_mean_se():
    xs = [-108.0, -115.0, -122.0, -129.0]
    mean, se = mean_se(xs)
    assert mean == pytest.approx(-118.5)
    assert se == pytest.approx(statistics.stdev(xs) / 2)
    assert mean_se([3.0]) == (3.0, 0.0)
    assert math.isnan(mean_se([3.0], single=float("nan"))[1])
    with pytest.raises(ValueError, match="at least one value"):
        mean_se([])
def test_system_conf_files_exist():
    from importlib.resources import files

    conf = files("torchrl_dr.conf")
    for s in registry.SYSTEMS.values():
        assert (conf / "env" / f"{s.name}.yaml").is_file()
        assert (conf / "experiment" / f"{s.experiment}.yaml").is_file()
        for e in s.eval_configs:
            assert (conf / "eval" / f"{e}.yaml").is_file()




def test_a_system_can_carry_its_hyperparameters_inline():
    hp = {"lengthscales": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], "signal_std": [0.5, 0.25], "noise_std": 0.01}
    s = registry.System("pendulum_copy", "torchrl_dr.envs.pendulum:PendulumSimulator", "torchrl_dr/PendulumCopy-v0",
                        state_dim=2, action_dim=1, angle_dims=(0,), budget=60, behavior="sac", experiment="pendulum",
                        eval_configs=("pendulum_length",), hyperparams=hp)
    assert s.gp_hyperparams == hp and s.gp_hyperparams is not hp
    from torchrl_dr.models import GPDynamicsModel

    model = GPDynamicsModel.from_simulator(s.simulator_cls(), hyperparams=s.gp_hyperparams)
    assert model.lengthscales.tolist() == hp["lengthscales"]
