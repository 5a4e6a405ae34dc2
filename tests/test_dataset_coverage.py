"""generate_dataset warns when its parallel episodes are shorter than the horizon."""

import warnings

import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_dr.envs import make_simulator
from torchrl_dr.envs.torchrl_env import SimulatorEnv
from torchrl_dr.data import generate_dataset, load_dataset


def _zero_policy():
    return TensorDictModule(lambda obs: torch.zeros(obs.shape[0], 1), in_keys=["observation"], out_keys=["action"])


def test_partial_episodes_warn(tmp_path):
    """250 transitions over 100 episodes = 3 steps each << H = 200: the coverage gap is reported."""
    env = SimulatorEnv(make_simulator("pendulum"), seed=0)
    with pytest.warns(RuntimeWarning, match="fewer than the horizon H=200"):
        generate_dataset(env, _zero_policy(), 250, tmp_path, num_envs=100)
    data = load_dataset(tmp_path).storage._storage
    assert int(data["next", "truncated"].sum()) == 0  # what the warning is about: no episode ended


def test_full_episodes_do_not_warn(tmp_path):
    """400 transitions over 2 episodes = exactly one full episode each: no warning, 2 truncations."""
    env = SimulatorEnv(make_simulator("pendulum"), seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        generate_dataset(env, _zero_policy(), 400, tmp_path, num_envs=2)
    data = load_dataset(tmp_path).storage._storage
    assert int(data["next", "truncated"].sum()) == 2
    assert int(data["next", "terminated"].sum()) == 0
