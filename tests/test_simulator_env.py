"""Tests of the TorchRL view (SimulatorEnv) and the gymnasium registration of the simulators."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_dr.envs import SimulatorEnv, make_simulator
from torchrl_dr.registry import system_names

NAMES = system_names()


@pytest.fixture(scope="module", params=NAMES)
def name(request):
    return request.param


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_check_env_specs(name, batch_size):
    env = SimulatorEnv(make_simulator(name), batch_size=batch_size, seed=0)
    check_env_specs(env, seed=0)


def test_batch_unlocked_rollout_matches_simulator(name):
    sim = make_simulator(name)
    env = SimulatorEnv(sim, seed=0)
    assert not env.batch_locked
    s0 = sim.sample_initial_state(5, generator=torch.Generator().manual_seed(1))
    td = env.reset(TensorDict({"observation": s0}, [5]), set_state=True)
    torch.testing.assert_close(td["observation"], s0)
    assert (td["step_count"] == 0).all()
    before = sim.num_queries
    roll = env.rollout(4, tensordict=td, auto_reset=False)
    assert roll.shape == (5, 4)
    assert sim.num_queries - before == 20
    oracle = make_simulator(name)
    s = s0
    for t in range(4):
        a = roll["action"][:, t]
        torch.testing.assert_close(roll["observation"][:, t], s)
        nxt = oracle.query(s, a)
        torch.testing.assert_close(roll["next", "observation"][:, t], nxt)
        torch.testing.assert_close(roll["next", "reward"][:, t, 0], oracle.reward(s, a, nxt))
        s = nxt
    torch.testing.assert_close(roll["next", "step_count"][:, -1, 0], torch.full((5,), 4))


def test_truncates_at_horizon(name):
    sim = make_simulator(name)
    env = SimulatorEnv(sim, batch_size=(2,), seed=0)
    roll = env.rollout(sim.horizon + 5)
    assert roll.shape == (2, sim.horizon)
    assert roll["next", "truncated"][:, -1].all()
    assert not roll["next", "truncated"][:, :-1].any()
    assert not roll["next", "terminated"].any()
    torch.testing.assert_close(roll["next", "done"], roll["next", "truncated"])


def test_reset_honours_step_count_and_state_alias():
    sim = make_simulator("pendulum")
    env = SimulatorEnv(sim, seed=0)
    td = TensorDict({"state": torch.zeros(2, 2), "step_count": torch.full((2, 1), sim.horizon - 1)}, [2])
    out = env.reset(td, set_state=True)
    torch.testing.assert_close(out["observation"], torch.zeros(2, 2))
    out["action"] = torch.zeros(2, 1)
    nxt = env.step(out)["next"]
    assert nxt["truncated"].all()


def test_reset_errors():
    env = SimulatorEnv(make_simulator("pendulum"), seed=0)
    with pytest.raises(ValueError, match="observation"):
        env.reset(TensorDict({}, [2]), set_state=True)
    with pytest.raises(ValueError, match="trailing dimension 2"):
        env.reset(TensorDict({"observation": torch.zeros(2, 3)}, [2]), set_state=True)
    bad = torch.zeros(2, 2)
    bad[0, 1] = float("nan")
    with pytest.raises(ValueError, match="observation"):
        env.reset(TensorDict({"observation": bad}, [2]), set_state=True)
    with pytest.raises(ValueError, match="Simulator"):
        SimulatorEnv("pendulum")


def test_seeded_resets_are_reproducible(name):
    a = SimulatorEnv(make_simulator(name), batch_size=(4,), seed=3).reset()["observation"]
    b = SimulatorEnv(make_simulator(name), batch_size=(4,), seed=3).reset()["observation"]
    c = SimulatorEnv(make_simulator(name), batch_size=(4,), seed=4).reset()["observation"]
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)


def test_noise_uses_env_generator():
    mk = lambda: SimulatorEnv(make_simulator("cartpole", noise_std=0.05), batch_size=(3,), seed=7)  # noqa: E731

    def policy(td):
        return td.set("action", torch.full((*td.batch_size, 1), 0.3))

    r1 = mk().rollout(5, policy=policy, break_when_any_done=False)
    r2 = mk().rollout(5, policy=policy, break_when_any_done=False)
    torch.testing.assert_close(r1["next", "observation"], r2["next", "observation"])
    det = SimulatorEnv(make_simulator("cartpole"), batch_size=(3,), seed=7).rollout(5, policy=policy)
    torch.testing.assert_close(r1["observation"][:, 0], det["observation"][:, 0])
    assert not torch.allclose(r1["next", "observation"], det["next", "observation"])


# ----------------------------------------------------------------------------- gymnasium
@pytest.fixture
def gym_ids():
    from torchrl_dr.envs import register_gym_envs

    register_gym_envs()


def test_importing_registers_no_gymnasium_id():
    import subprocess
    import sys

    code = (
        "import gymnasium as gym\n"
        "import torchrl_dr, torchrl_dr.envs, torchrl_dr.envs.gym_envs\n"
        "assert not [i for i in gym.registry if i.startswith('torchrl_dr/')], 'registered on import'\n"
        "env = gym.make('torchrl_dr.envs.gym_registration:torchrl_dr/Pendulum-v0', l=1.5)\n"
        "assert env.unwrapped.simulator.params['l'] == 1.5\n"
        "torchrl_dr.register_gym_envs()\n"
        "assert sorted(i for i in gym.registry if i.startswith('torchrl_dr/')) == sorted(torchrl_dr.envs.GYM_IDS)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.filterwarnings("ignore::UserWarning")  # check_env's advice on unbounded boxes
@pytest.mark.parametrize("env_id", ["torchrl_dr/Pendulum-v0", "torchrl_dr/Cartpole-v0", "torchrl_dr/Reacher-v0"])
def test_gymnasium_ids(env_id, gym_ids):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    from torchrl_dr.envs import GYM_IDS

    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    sim = env.unwrapped.simulator
    assert sim.name == GYM_IDS[env_id]
    obs, _ = env.reset(seed=0)
    obs2, _ = gym.make(env_id).reset(seed=0)
    np.testing.assert_array_equal(obs, obs2)
    steps, truncated, terminated = 0, False, False
    while not (truncated or terminated):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert sim.reward_bounds[0] - 1e-5 <= reward <= sim.reward_bounds[1]
        steps += 1
    assert truncated and not terminated and steps == sim.horizon


def test_gymnasium_knobs_state_reset_and_torchrl_wrapper(gym_ids):
    import gymnasium as gym
    from torchrl.envs import GymEnv

    env = gym.make("torchrl_dr/Pendulum-v0", l=1.5)
    assert env.unwrapped.simulator.params["l"] == 1.5
    obs, _ = env.reset(seed=0, options={"state": [0.5, 0.0]})
    np.testing.assert_allclose(obs, [0.5, 0.0])
    nxt, reward, *_ = env.step(np.zeros(1, dtype=np.float32))
    expected = make_simulator("pendulum", l=1.5).query(torch.tensor([0.5, 0.0]), torch.zeros(1))
    np.testing.assert_allclose(nxt, expected.numpy(), rtol=1e-6)
    with pytest.raises(ValueError, match="valid parameters"):
        gym.make("torchrl_dr/Pendulum-v0", length=1.5)
    with pytest.raises(ValueError, match="trailing dimension 2"):
        env.reset(options={"state": [0.5, 0.0, 1.0]})
    check_env_specs(GymEnv("torchrl_dr/Cartpole-v0"), seed=0)
    skip = gym.make("torchrl_dr/Pendulum-v0", frameskip=3)
    skip.reset(seed=0, options={"state": [0.5, 0.0]})
    out, r3, *_ = skip.step(np.zeros(1, dtype=np.float32))
    sim = make_simulator("pendulum")
    s, total = torch.tensor([0.5, 0.0]), 0.0
    for _ in range(3):
        n = sim.query(s, torch.zeros(1))
        total += sim.reward(s, torch.zeros(1), n).item()
        s = n
    np.testing.assert_allclose(out, s.numpy(), rtol=1e-6)
    assert r3 == pytest.approx(total, rel=1e-5)
    assert skip.unwrapped.simulator.num_queries == 3
