"""The harness on any TorchRL env built by a knob factory (RewardSum / StepCounter returns)."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import GymEnv
from torchrl.envs.utils import step_mdp

from torchrl_dr.envs import make_simulator
from torchrl_dr.envs.torchrl_env import SimulatorEnv
from torchrl_dr.eval.harness import (
    RESULT_COLUMNS,
    EnvSweep,
    EvalMethod,
    env_rollout_returns,
    evaluate_env_sweeps,
)

gymnasium = pytest.importorskip("gymnasium")


def _pendulum(g: float) -> GymEnv:
    """The knob factory: gymnasium's Pendulum-v1 with gravity g (a TorchRL GymEnv)."""
    return GymEnv("Pendulum-v1", g=g)


class _Damping(nn.Module):
    """A deterministic policy on Pendulum-v1's [cos θ, sin θ, θ̇]: u = clamp(-2 sin θ - 0.5 θ̇)."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (-2.0 * obs[..., 1:2] - 0.5 * obs[..., 2:3]).clamp(-2.0, 2.0)


def _policy() -> TensorDictModule:
    return TensorDictModule(_Damping(), in_keys=["observation"], out_keys=["action"])


def _manual_returns(g: float, episodes: int, max_steps: int, seed: int, policy) -> tuple[list[float], list[int]]:
    env = _pendulum(g)
    env.set_seed(seed)
    returns, lengths = [], []
    for _ in range(episodes):
        td = env.reset()
        ret, t = torch.zeros((), dtype=torch.float64), 0
        while True:
            td = env.step(policy(td))
            ret = ret + td["next", "reward"].double().sum()
            t += 1
            if bool(td["next", "done"].any()) or t == max_steps:
                break
            td = step_mdp(td)
        returns.append(float(ret))
        lengths.append(t)
    env.close()
    return returns, lengths


def test_env_rollout_returns_equal_a_manual_rollout():
    policy = _policy()
    returns, lengths = env_rollout_returns(_pendulum(7.0), policy, episodes=3, max_steps=40, seed=5)
    ref_returns, ref_lengths = _manual_returns(7.0, 3, 40, 5, policy)
    assert returns.dtype == torch.float64 and lengths.tolist() == ref_lengths == [40, 40, 40]
    assert returns.tolist() == ref_returns  # float64 accumulation in the same order: exact
    assert len(set(ref_returns)) == 3  # three different episodes
    # the env's own time limit (200) ends episodes before a larger cap
    _, lengths = env_rollout_returns(_pendulum(7.0), policy, episodes=1, max_steps=500, seed=5)
    assert lengths.tolist() == [200]


def test_evaluate_env_sweeps_rows_knobs_and_common_random_numbers():
    policy = _policy()
    zero = TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], 1), in_keys=["observation"], out_keys=["action"])
    methods = [EvalMethod("damping", policy, queries=7), EvalMethod("zero", zero)]
    sweeps = [EnvSweep("gravity", _pendulum, [5.0, 15.0]),
              EnvSweep("random_action", _pendulum, [0.0, 1.0], random_action=True, nominal=10.0)]
    rows = evaluate_env_sweeps("Pendulum-v1", methods, sweeps, max_steps=30, episodes=2, seed=3)
    assert len(rows) == 2 * 2 * 2 * 2 and all(set(r) == set(RESULT_COLUMNS) for r in rows)
    by = {(r["method"], r["perturbation"], r["value"], r["episode"]): r["return"] for r in rows}
    assert all(r["queries"] == 7 for r in rows if r["method"] == "damping")
    # the knob reaches the env: another gravity, other returns
    assert by[("damping", "gravity", 5.0, 0)] != by[("damping", "gravity", 15.0, 0)]
    # e = 1 ignores the policy: both methods get the same uniform actions on the same episodes
    assert by[("damping", "random_action", 1.0, 0)] == by[("zero", "random_action", 1.0, 0)]
    assert by[("damping", "random_action", 0.0, 0)] != by[("zero", "random_action", 0.0, 0)]
    # e = 0 is the nominal env, and the rows are a pure function of the seed
    again = evaluate_env_sweeps("Pendulum-v1", methods, sweeps, max_steps=30, episodes=2, seed=3)
    assert [r["return"] for r in again] == [r["return"] for r in rows]


def test_simulator_env_from_a_factory_and_batched_episodes():
    """The project's simulators through the same path: SimulatorEnv of a perturbed simulator."""
    sim = make_simulator("pendulum")

    def factory(p: float) -> SimulatorEnv:
        return SimulatorEnv(sim.perturbed("m", p))

    zero = TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], 1, dtype=obs.dtype), in_keys=["observation"],
                            out_keys=["action"])
    returns, lengths = env_rollout_returns(factory(0.0), zero, episodes=2, max_steps=sim.horizon, seed=0)
    assert lengths.tolist() == [sim.horizon] * 2 and torch.isfinite(returns).all()


def test_bad_env_sweeps_raise():
    with pytest.raises(ValueError, match="callable"):
        EnvSweep("x", 3.0, [1.0])
    with pytest.raises(ValueError, match="empty"):
        EnvSweep("x", _pendulum, [])
    with pytest.raises(ValueError, match="nominal"):
        EnvSweep("x", _pendulum, [0.5], random_action=True)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        EnvSweep("x", _pendulum, [1.5], random_action=True, nominal=10.0)
    with pytest.raises(ValueError, match="EnvBase"):
        EnvSweep("x", lambda g: object(), [1.0]).make_env(1.0)
    with pytest.raises(ValueError, match="max_steps"):
        env_rollout_returns(_pendulum(10.0), _policy(), episodes=1, max_steps=0, seed=0)


def test_batched_env_runs_its_episodes_at_once():
    from torchrl.envs import SerialEnv

    policy = _policy()
    returns, lengths = env_rollout_returns(SerialEnv(2, lambda: _pendulum(7.0)), policy, episodes=2, max_steps=25,
                                           seed=4)
    env = SerialEnv(2, lambda: _pendulum(7.0))
    env.set_seed(4)
    td = env.reset()
    ref = torch.zeros(2, dtype=torch.float64)
    for _ in range(25):
        td = env.step(policy(td))
        ref += td["next", "reward"].double().reshape(2)
        td = step_mdp(td)
    env.close()
    assert lengths.tolist() == [25, 25]
    assert returns.tolist() == ref.tolist()
    with pytest.raises(ValueError, match="batched env of 2"):
        env_rollout_returns(SerialEnv(2, lambda: _pendulum(7.0)), policy, episodes=3, max_steps=5, seed=0)
