"""The adaptive actor-critic route: history input and per-episode gain randomisation over the gain set."""

from __future__ import annotations

import contextlib
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from test_robust_planning import _ac_settings, _pendulum_gp
from torchrl_dr.data.keys import HISTORY_KEYS
from torchrl_dr.eval.harness import env_rollout_returns, rollout_returns, wants_history
from torchrl_dr.planners import actor_critic as ac_mod
from torchrl_dr.planners.actor_critic import RobustActorCritic, history_observation
from torchrl_dr.planners.build import fit_planner, load_planner, make_planner, make_policy, planner_key, save_planner


class _Killed(Exception):
    pass


@contextlib.contextmanager
def _killed_at_second_checkpoint(module):
    """Runs the block with ``module.save_atomic`` dying right after its second checkpoint (a kill)."""
    real, calls = module.save_atomic, []

    def dying_save(state, path):
        real(state, path)
        calls.append(path)
        if len(calls) == 2:
            raise _Killed

    module.save_atomic = dying_save
    try:
        with pytest.raises(_Killed):
            yield
    finally:
        module.save_atomic = real
    assert len(calls) == 2


def _dr_settings(history=True, gain_randomization=True, rho=1.0):
    s = _ac_settings(target="gain", rho=rho)
    s["actor_critic"].update(history=history, gain_randomization=gain_randomization)
    return s


def test_history_observation_is_state_last_action_and_wrapped_change():
    s = torch.tensor([[math.pi - 0.05, 1.0]], dtype=torch.float64)
    prev = torch.tensor([[-math.pi + 0.05, 3.0]], dtype=torch.float64)
    a = torch.tensor([[0.7]], dtype=torch.float64)
    o = history_observation(s, prev, a, angle_dims=[0])
    assert o.shape == (1, 5)
    torch.testing.assert_close(o[0, :2], s[0])
    assert float(o[0, 2]) == pytest.approx(0.7)
    assert float(o[0, 3]) == pytest.approx(-0.1)  # across +-pi the change is the short way round, not 2 pi - 0.1
    assert float(o[0, 4]) == pytest.approx(-2.0)
    # at t = 0 (prev = s) the change is 0
    assert torch.equal(history_observation(s, s, a, [0])[0, 3:], torch.zeros(2, dtype=torch.float64))


def test_each_model_episode_holds_one_gain_of_the_set_and_steps_with_it():
    sim, gp = _pendulum_gp()
    planner = make_planner(gp, sim, _dr_settings(rho=0.75), seed=0)
    ac = RobustActorCritic(planner, hidden=[8], num_envs=64, updates=1, batch_size=4, seed=0,
                           history=True, gain_randomization=True)
    env = ac._reset(64, torch.Generator().manual_seed(0))
    g = env["gain"]
    assert ((g >= 0.25) & (g <= 1.75)).all() and float(g.std()) > 0.1  # drawn over [1 - rho, 1 + rho]
    a = torch.rand(64, 1, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 4 - 2
    nxt, r = ac._atoms(env["state"], a, gain=g)
    assert nxt.shape == (64, 1, 2) and r.shape == (64, 1)
    s = env["state"]
    passive = planner.dynamics(s, planner.passive_action.expand(64, -1)).double()
    want = planner.scaled_step(passive, planner.dynamics(s, a).double(), g[:, None])
    torch.testing.assert_close(nxt[:, 0], want)
    # at gain 1 the step is the nominal model's projected mean
    one, _ = ac._atoms(s, a, gain=torch.ones(64, dtype=torch.float64))
    torch.testing.assert_close(one[:, 0], planner.project(planner.dynamics(s, a).double()))
    # the gain stays for the episode; a restart draws new ones only where an episode ended
    after = ac._advance(env, a, nxt[:, 0])
    assert torch.equal(after["gain"], g) and torch.equal(after["prev_state"], s) and torch.equal(after["prev_action"], a)
    over = torch.arange(64) < 32
    fresh = ac._reset(64, torch.Generator().manual_seed(9))
    mixed = ac._restart(after, over, fresh)
    assert torch.equal(mixed["gain"][32:], g[32:]) and torch.equal(mixed["gain"][:32], fresh["gain"][:32])
    assert torch.equal(mixed["prev_state"][:32], mixed["state"][:32])  # a fresh episode starts with no change
    # the critic target under the episode's own gain is the nominal one of its single atom
    rr, vv = torch.rand(5, 1, dtype=torch.float64), torch.rand(5, 1, dtype=torch.float64)
    batch = TensorDict({"observation": torch.zeros(5, ac.obs_dim), "action": torch.zeros(5, 1)}, batch_size=[5])
    torch.testing.assert_close(ac._target(rr, vv, batch).double(), (rr + planner.gamma * vv)[:, 0], rtol=1e-6, atol=1e-6)


def test_history_policy_acts_in_the_box_deterministically_reloads_and_runs_in_the_harness(tmp_path):
    sim, gp = _pendulum_gp()
    settings = _dr_settings()
    planner, info = fit_planner(gp, sim, settings, seed=0)
    again, _ = fit_planner(gp, sim, settings, seed=0)
    assert sim.num_queries == 0 and math.isfinite(info["final_mean_target"])
    policy = make_policy(planner, settings, 0)
    assert list(policy.in_keys) == ["observation", *HISTORY_KEYS]
    g = torch.Generator().manual_seed(3)
    s = sim.sample_state_space(16, generator=g)
    prev = sim.sample_state_space(16, generator=g)
    prev_a = torch.rand(16, 1, generator=g, dtype=s.dtype) * 4 - 2
    act = policy(s, prev, prev_a)
    low, high = sim.action_bounds
    assert act.shape == (16, 1) and ((act >= low) & (act <= high)).all()
    assert torch.equal(act, make_policy(again, settings, 0)(s, prev, prev_a))  # same seed, same networks
    assert not torch.equal(act, policy(s, s, torch.zeros_like(prev_a)))  # the history is read
    save_planner(planner, info, tmp_path)
    _, loaded = load_planner(gp, sim, settings, 0, tmp_path)
    assert torch.equal(act, loaded(s, prev, prev_a))
    from torchrl_dr.planners import as_tensordict_policy

    td_policy = as_tensordict_policy(loaded)
    assert wants_history(td_policy)
    returns = rollout_returns(sim, td_policy, 4, torch.Generator().manual_seed(0))
    assert returns.shape == (4,) and torch.isfinite(returns).all()
    # on f_hat the rollout carries the history too (the model return of the price rule and the logs)
    _, ret = planner.rollout(policy, sim.sample_initial_state(3, generator=torch.Generator().manual_seed(1)), 5)
    assert torch.isfinite(ret).all()


class _Recorder(nn.Module):
    """A policy with memory that records what the harness gives it (and acts by a fixed rule)."""

    in_keys = ["observation", *HISTORY_KEYS]

    def __init__(self):
        super().__init__()
        self.seen: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def forward(self, observation, prev_observation, prev_action):
        self.seen.append((observation.clone(), prev_observation.clone(), prev_action.clone()))
        return torch.tanh(observation[..., :1]) * 2


def test_harness_gives_a_memory_policy_the_previous_state_and_the_applied_action():
    from torchrl_dr.envs import make_simulator

    sim = make_simulator("pendulum")
    rec = _Recorder()
    policy = TensorDictModule(rec, in_keys=rec.in_keys, out_keys=["action"])
    rollout_returns(sim, policy, 3, torch.Generator().manual_seed(0), random_action_prob=0.5)
    first = rec.seen[0]
    assert torch.equal(first[1], first[0]) and torch.equal(first[2], torch.zeros(3, 1, dtype=first[2].dtype))
    replaced = 0
    for (s0, _, _), (s1, prev1, a1) in zip(rec.seen[:-1], rec.seen[1:]):
        assert torch.equal(prev1, s0)
        # the action the simulator applied took s0 to s1 (after any random replacement)
        torch.testing.assert_close(sim.query(s0, a1), s1)
        replaced += int((a1 - torch.tanh(s0[..., :1]) * 2).abs().max() > 1e-9)
    assert replaced > 0  # some of those were the random-action perturbation's, not the policy's
    plain = TensorDictModule(lambda o: torch.zeros(*o.shape[:-1], 1, dtype=o.dtype), in_keys=["observation"],
                             out_keys=["action"])
    assert not wants_history(plain)


def test_torchrl_env_sweeps_refuse_a_memory_policy_up_front():
    rec = _Recorder()
    policy = TensorDictModule(rec, in_keys=rec.in_keys, out_keys=["action"])
    with pytest.raises(ValueError, match="prev_observation"):
        env_rollout_returns(None, policy, 2, 5, seed=0)
    assert not rec.seen


def test_killed_adaptive_fit_resumes_bit_identically(tmp_path):
    sim, gp = _pendulum_gp()
    settings = _dr_settings()
    full, _ = fit_planner(gp, sim, settings, seed=1)

    with _killed_at_second_checkpoint(ac_mod):
        fit_planner(gp, sim, settings, seed=1, work_dir=tmp_path)
    resumed, _ = fit_planner(gp, sim, settings, seed=1, work_dir=tmp_path)
    for key, value in full.actor_critic.loss.state_dict().items():
        assert torch.equal(value, resumed.actor_critic.loss.state_dict()[key]), key


def test_the_adaptive_settings_enter_the_key_only_when_on():
    base = _ac_settings(target="gain", rho=1.0)
    key = planner_key(base)
    assert "history" not in key["actor_critic"] and "gain_randomization" not in key["actor_critic"]
    on = _dr_settings()
    assert planner_key(on) != key and planner_key(on)["actor_critic"]["history"] is True
    off = _dr_settings(history=False, gain_randomization=False)
    assert planner_key(off) == key


def test_the_adaptive_settings_are_checked_where_the_actor_critic_is_built():
    """(The config-level checks, before any work, are in tests/test_validation.py's BAD_CONFIGS.)"""
    sim, gp = _pendulum_gp()
    planner = make_planner(gp, sim, _ac_settings(target="tv_s", rho=0.2), seed=0)
    with pytest.raises(ValueError, match="tv_s"):
        RobustActorCritic(planner, hidden=[8], history=True)
    planner = make_planner(gp, sim, _ac_settings(target="ksample", rho=0.2), seed=0)
    with pytest.raises(ValueError, match="target='gain'"):
        RobustActorCritic(planner, hidden=[8], gain_randomization=True)


def test_stacked_adaptive_runs_track_their_sequential_fits_with_their_own_boxes(tmp_path):
    """Stacked (lean) history + gain-randomised runs: each run's numbers as its sequential fit's, though the
    runs' networks normalise the state change by boxes of their own (measured from each run's draws)."""
    from torchrl_dr.planners import actor_critic_stacked as stacked_mod
    from torchrl_dr.planners.actor_critic_stacked import fit_actor_critics_stacked
    from torchrl_dr.planners.build import _actor_critic

    sim, gp = _pendulum_gp()
    settings = _dr_settings()

    def acs():
        return [_actor_critic(make_planner(gp, sim, settings, s), settings, s, "main") for s in (1, 5)]

    sequential = acs()
    seq_hist = [ac.fit() for ac in sequential]
    stacked = acs()
    from torchrl_dr.trainers.sac_stacked_update import _features_of

    boxes = [_features_of(ac.loss).box.half_width for ac in stacked]
    assert not torch.equal(boxes[0], boxes[1])
    hists = fit_actor_critics_stacked(stacked)
    for ref, ac, hr, h in zip(sequential, stacked, seq_hist, hists):
        sa, sb = ref.loss.state_dict(), ac.loss.state_dict()
        assert max(float((v - sb[k]).abs().max()) for k, v in sa.items()) < 1e-5
        torch.testing.assert_close(torch.tensor(h.model_return), torch.tensor(hr.model_return), rtol=1e-4, atol=1e-2)

    path = tmp_path / "ac.pt"
    with _killed_at_second_checkpoint(stacked_mod):
        fit_actor_critics_stacked(acs(), checkpoint_path=path, checkpoint_every=8)
    resumed = acs()
    fit_actor_critics_stacked(resumed, checkpoint_path=path, checkpoint_every=8)
    for a, b in zip(stacked, resumed):
        for key, value in a.loss.state_dict().items():
            assert torch.equal(value, b.loss.state_dict()[key]), key
    assert sim.num_queries == 0
