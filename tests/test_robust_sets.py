"""The action-robust, model-error ("delta") and actuator-gain ("gain") targets against tabular oracles.

Each target is checked three ways: against an independent tabular robust value iteration on a
1-D chain whose atoms land on the grid's nodes; by the guarantee of its set (the robust value is
a lower bound of the value of its own policy under any member of the set, e.g. a random action
with probability rho, or a model whose changes are half as large); and by the claim that it is
not R-contamination (it is not the nominal planner at a shorter discount).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_dr.config import register_configs, validate
from torchrl_dr.planners import GridValueFunction, RobustFittedValueIteration, delta_factors, gain_factors

GRID = np.linspace(-1.0, 1.0, 21)  # nodes 0.1 apart
ACTIONS = np.array([-1.0, 0.0, 1.0])
GAMMA = 0.9
CONF = str(Path(__file__).resolve().parent.parent / "conf")
register_configs()


def _reward(s2):
    return 1.0 - s2**2


def _planner(target, rho, gamma=GAMMA, step=0.2, drift=0.0):
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    return RobustFittedValueIteration(
        dynamics=lambda s, a: s + drift + step * a,
        noise_std=0.0,
        reward_fn=lambda s, a, s2: _reward(s2[..., 0]),
        reward_bounds=(0.0, 1.0),
        state_sampler=lambda n, g: nodes,
        actions=torch.tensor(ACTIONS, dtype=torch.float64)[:, None],
        value_fn=GridValueFunction([-1.0], [1.0], 21),
        gamma=gamma,
        rho=rho,
        target=target,
        state_bounds=(torch.tensor([-1.0]), torch.tensor([1.0])),
        noise_atoms=torch.zeros(1, 1, dtype=torch.float64),
        atom_weights=torch.ones(1, dtype=torch.float64),
    )


def _idx(x):
    return np.rint((np.clip(x, -1.0, 1.0) + 1.0) / 0.1).astype(int)


def _next(step=0.2):
    return np.clip(GRID[:, None] + step * ACTIONS[None, :], -1.0, 1.0)  # [S, A]


# ---------------------------------------------------------------- tabular oracles (independent of the planner)
def _tabular_action_robust(rho, iterations, gamma=GAMMA):
    """PR-MDP value iteration: with probability rho the worst action is taken."""
    nxt = _next()
    idx, r = _idx(nxt), _reward(nxt)
    v = np.zeros_like(GRID)
    for _ in range(iterations):
        y = r + gamma * v[idx]  # [S, A]
        v = ((1 - rho) * y + rho * y.min(-1, keepdims=True)).max(-1)
    return v


def _tabular_delta(rho, iterations, gamma=GAMMA):
    """Robust VI where the adversary scales the change s' - s by 1, 1 + rho or 1 - rho (1-D)."""
    change = 0.2 * ACTIONS[None, :] * np.ones((GRID.size, 1))
    outs = [np.clip(GRID[:, None] + f * change, -1.0, 1.0) for f in (1.0, 1.0 + rho, 1.0 - rho)]
    v = np.zeros_like(GRID)
    for _ in range(iterations):
        q = np.min([_reward(s2) + gamma * v[_idx(s2)] for s2 in outs], axis=0)
        v = q.max(-1)
    return v


def _tabular_gain(rho, iterations, gamma=GAMMA, drift=0.1):
    """Robust VI where the adversary scales the action's effect 0.2 a by a gain 1, 1 + rho or 1 - rho."""
    outs = [np.clip(GRID[:, None] + drift + c * 0.2 * ACTIONS[None, :], -1.0, 1.0) for c in (1.0, 1.0 + rho, 1.0 - rho)]
    v = np.zeros_like(GRID)
    for _ in range(iterations):
        v = np.min([_reward(s2) + gamma * v[_idx(s2)] for s2 in outs], axis=0).max(-1)
    return v


def _evaluate(policy_idx, transition, iterations=400, gamma=GAMMA):
    """Tabular policy evaluation: transition(a_idx [S]) -> (probabilities [S, M], next idx [S, M], rewards [S, M])."""
    v = np.zeros_like(GRID)
    p, idx, r = transition(policy_idx)
    for _ in range(iterations):
        v = (p * (r + gamma * v[idx])).sum(-1)
    return v


# ---------------------------------------------------------------- the targets
def test_action_robust_target_matches_tabular_pr_mdp():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("action", 0.3)
    planner.fit(80, 21, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(planner.value(nodes).numpy(), _tabular_action_robust(0.3, 80), atol=1e-8)


def test_delta_target_matches_tabular_robust_vi():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("delta", 0.5)
    planner.fit(80, 21, torch.Generator().manual_seed(0))
    want = _tabular_delta(0.5, 80)
    np.testing.assert_allclose(planner.value(nodes).numpy(), want, atol=1e-8)
    nominal = _planner("nominal", 0.5)
    nominal.fit(80, 21, torch.Generator().manual_seed(0))
    assert (nominal.value(nodes).numpy() - want).max() > 1e-3  # the set is not inert


def test_gain_target_matches_tabular_robust_vi_and_leaves_the_drift_alone():
    """s' = s + 0.1 + 0.2 a: the adversary scales 0.2 a, not the passive drift 0.1 (which delta would scale)."""
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("gain", 0.5, drift=0.1)
    planner.fit(80, 21, torch.Generator().manual_seed(0))
    want = _tabular_gain(0.5, 80)
    np.testing.assert_allclose(planner.value(nodes).numpy(), want, atol=1e-8)
    for other in ("nominal", "delta"):
        p = _planner(other, 0.5, drift=0.1)
        p.fit(80, 21, torch.Generator().manual_seed(0))
        assert np.abs(p.value(nodes).numpy() - want).max() > 1e-3, other  # neither inert nor the delta set


def test_gain_atoms_are_the_model_with_scaled_actuators_on_control_affine_dynamics():
    """For s' = g(s) + B a the atom of gain c is the model at the action a_0 + c (a - a_0), a_0 the box centre."""
    planner = _planner("gain", 0.4, drift=0.1)
    planner.actions = torch.tensor([[-1.0], [0.5], [2.0]], dtype=torch.float64)  # centre a_0 = 0.5
    planner.passive_action = torch.tensor([0.5], dtype=torch.float64)
    planner._box = None  # no projection: compare the raw affine maps
    s = torch.tensor([[-0.3], [0.2]], dtype=torch.float64)
    a = torch.tensor([[1.5], [-1.0]], dtype=torch.float64)
    atoms = planner.gain_atoms(s, planner.dynamics(s, a), 0.4)  # [2, 3, 1]
    for i, c in enumerate((1.0, 1.4, 0.6)):
        torch.testing.assert_close(atoms[:, i], planner.dynamics(s, 0.5 + c * (a - 0.5)), rtol=0, atol=1e-12)
    assert torch.equal(gain_factors(0.4), torch.tensor([1.0, 1.4, 0.6], dtype=torch.float64))
    assert gain_factors(torch.tensor([0.1, 0.2], dtype=torch.float64)).shape == (2, 3)


def test_gain_value_lower_bounds_its_policy_under_stronger_and_weaker_actuators():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("gain", 0.5, drift=0.1)
    planner.fit(300, 21, torch.Generator().manual_seed(0))
    pi = planner.q_values(nodes).argmax(-1).numpy()
    for gain in (0.5, 1.0, 1.5):
        def transition(a_idx, gain=gain):
            s2 = np.clip(GRID + 0.1 + gain * 0.2 * ACTIONS[a_idx], -1.0, 1.0)[:, None]
            return np.ones((GRID.size, 1)), _idx(s2), _reward(s2)
        assert (planner.value(nodes).numpy() <= _evaluate(pi, transition) + 1e-8).all(), gain


def test_action_robust_value_lower_bounds_its_policy_under_random_actions():
    """The set contains "a uniformly random action with probability e <= rho": V_rho <= V^pi_e."""
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    rho = 0.3
    planner = _planner("action", rho)
    planner.fit(300, 21, torch.Generator().manual_seed(0))
    pi = planner.q_values(nodes).argmax(-1).numpy()
    nxt = _next()
    for e in (0.0, 0.1, rho):
        def transition(a_idx, e=e):
            s = np.arange(GRID.size)
            p = np.full((GRID.size, 3), e / 3)
            p[s, a_idx] += 1 - e
            return p, _idx(nxt), _reward(nxt)
        assert (planner.value(nodes).numpy() <= _evaluate(pi, transition) + 1e-8).all(), e


def test_delta_value_lower_bounds_its_policy_under_weaker_dynamics():
    """The set contains the model whose changes are (1 - rho / 2) as large: V_rho <= V^pi there."""
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("delta", 0.5)
    planner.fit(300, 21, torch.Generator().manual_seed(0))
    pi = planner.q_values(nodes).argmax(-1).numpy()
    for factor in (0.5, 1.0, 1.5):  # the vertices of [1 - rho, 1 + rho]
        def transition(a_idx, factor=factor):
            s2 = np.clip(GRID + factor * 0.2 * ACTIONS[a_idx], -1.0, 1.0)[:, None]
            return np.ones((GRID.size, 1)), _idx(s2), _reward(s2)
        assert (planner.value(nodes).numpy() <= _evaluate(pi, transition) + 1e-8).all(), factor


@pytest.mark.parametrize("target,rho", [("action", 0.4), ("delta", 0.5), ("gain", 0.5)])
def test_the_new_sets_are_not_r_contamination(target, rho):
    """Unlike TV over S, these values are not the nominal value at gamma (1 - rho) up to a constant."""
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    robust, short = _planner(target, rho, drift=0.1), _planner("nominal", rho, gamma=GAMMA * (1 - rho), drift=0.1)
    robust.fit(300, 21, torch.Generator().manual_seed(0))
    short.fit(300, 21, torch.Generator().manual_seed(0))
    gap = (robust.value(nodes) - short.value(nodes)).numpy()
    assert gap.max() - gap.min() > 1e-2


def test_delta_factors_are_the_vertices_and_take_per_pair_radii():
    f = delta_factors(3, 0.2)
    assert f.shape == (9, 3)
    assert torch.equal(f[0], torch.ones(3, dtype=torch.float64))
    assert torch.allclose(f[1:4], 1 + 0.2 * torch.eye(3, dtype=torch.float64))
    assert torch.allclose(f[4:7], 1 - 0.2 * torch.eye(3, dtype=torch.float64))
    assert torch.allclose(f[7], torch.full((3,), 1.2, dtype=torch.float64))
    per = delta_factors(2, torch.tensor([[0.1, 0.5]], dtype=torch.float64))
    assert per.shape == (1, 2, 7, 2) and float(per[0, 1, 1, 0]) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="ds must be >= 1"):
        delta_factors(0, 0.1)


def test_delta_atoms_take_the_change_modulo_two_pi_on_angles():
    """A step across +-pi is a small change, not a 2 pi jump the factors would blow up."""
    planner = RobustFittedValueIteration(
        lambda s, a: s, 0.0, lambda s, a, s2: s2[..., 0], (-4.0, 4.0), lambda n, g: torch.zeros(n, 1),
        torch.zeros(2, 1), GridValueFunction([-np.pi], [np.pi], 9, periodic_dims=(0,)), target="delta", rho=0.5,
        angle_dims=(0,))
    s = torch.tensor([[np.pi - 0.05]], dtype=torch.float64)
    mean = torch.tensor([[-np.pi + 0.05]], dtype=torch.float64)  # a change of +0.1 across the seam
    atoms = planner.delta_atoms(s, mean, 0.5)[0, :, 0]
    moved = torch.remainder(atoms - s[0, 0] + np.pi, 2 * np.pi) - np.pi
    torch.testing.assert_close(moved, torch.tensor([0.1, 0.15, 0.05, 0.15, 0.05], dtype=torch.float64))


@pytest.mark.parametrize("target", ["action", "delta", "gain"])
@pytest.mark.parametrize("rho", [0.0, 1.5, float("nan")])
def test_bad_radius_of_the_new_sets_is_rejected_with_its_range(target, rho):
    with pytest.raises(ValueError, match=r"must be finite and lie in \(0, 1\]"):
        _planner(target, rho)


def test_unsupported_combinations_are_rejected_up_front():
    from torchrl_dr.planners import make_planner
    from torchrl_dr.planners.actor_critic import RobustActorCritic

    from tests.test_robust_planning import _pendulum_gp, _settings

    sim, gp = _pendulum_gp()
    for target in ("delta", "gain"):
        with pytest.raises(ValueError, match=f"target='{target}' needs radius_rule='fixed' or 'price'"):
            make_planner(gp, sim, _settings(target=target, radius_rule="calibrated"), seed=0)
    with pytest.raises(ValueError, match="target='action' needs the Q of every action"):
        RobustActorCritic(make_planner(gp, sim, _settings(target="action", rho=0.2), seed=0), updates=1)
    for over, msg in ((["algo.mvr_rfvi.target=action", "algo.mvr_rfvi.route=actor_critic"],
                       "target='action' needs the Q of every action"),
                      (["algo.mvr_rfvi.target=delta", "algo.mvr_rfvi.radius_rule=calibrated"],
                       "target='delta' scales the model's predicted change"),
                      (["algo.mvr_rfvi.target=gain", "algo.mvr_rfvi.radius_rule=calibrated"],
                       "target='gain' scales the model's predicted change"),
                      (["algo.mvr_rfvi.target=gain", "algo.mvr_rfvi.rho=1.5"], r"rho=1.5 must be in \(0, 1\]"),
                      (["algo.mvr_rfvi.target=delta", "algo.mvr_rfvi.rho=2.0"], r"rho=2.0 must be in \(0, 1\]")):
        with initialize_config_dir(config_dir=CONF, version_base="1.3"):
            cfg = compose(config_name="config", overrides=["experiment=smoke", *over])
        with pytest.raises(ValueError, match=msg):
            validate(cfg)


@pytest.mark.parametrize("target", ["action", "delta", "gain"])
def test_new_targets_fit_on_the_pendulum_gp_and_act_in_the_box(target):
    from torchrl_dr.planners import fit_planner, make_policy

    from tests.test_robust_planning import _pendulum_gp, _settings

    sim, gp = _pendulum_gp()
    settings = _settings(target=target, rho=0.3)
    planner, info = fit_planner(gp, sim, settings, seed=0)
    obs = sim.sample_state_space(8, generator=torch.Generator().manual_seed(1))
    act = make_policy(planner, settings, seed=0)(obs)
    low, high = sim.action_bounds
    assert ((act >= low) & (act <= high)).all() and torch.equal(act, make_policy(planner, settings, 0)(obs))
    assert info["rho"] == 0.3 and sim.num_queries == 0


def test_actor_critic_delta_target_is_the_min_over_the_rescaled_atoms():
    from tensordict import TensorDict

    from torchrl_dr.planners import make_planner
    from torchrl_dr.planners.actor_critic import RobustActorCritic

    from tests.test_robust_planning import _ac_settings, _pendulum_gp

    sim, gp = _pendulum_gp()
    planner = make_planner(gp, sim, _ac_settings(target="delta", rho=0.3), seed=0)
    ac = RobustActorCritic(planner, hidden=[8], num_envs=2, updates=1, batch_size=4, seed=0)
    s = sim.sample_state_space(3, generator=torch.Generator().manual_seed(0)).double()
    a = torch.zeros(3, 1, dtype=torch.float64)
    nxt, r = ac._atoms(s, a)
    assert nxt.shape == (3, 7, 2) and r.shape == (3, 7)
    torch.testing.assert_close(nxt[:, 0], planner.step_mean(s, a)[0])
    v = torch.rand(3, 7, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    batch = TensorDict({"observation": s.float(), "action": a.float()}, batch_size=[3])
    y = ac._target(r, v, batch).double()
    torch.testing.assert_close(y, (r + planner.gamma * v).min(-1).values, rtol=1e-6, atol=1e-6)


def test_actor_critic_gain_target_is_the_min_over_the_actuator_gains():
    from tensordict import TensorDict

    from torchrl_dr.planners import make_planner
    from torchrl_dr.planners.actor_critic import RobustActorCritic

    from tests.test_robust_planning import _ac_settings, _pendulum_gp

    sim, gp = _pendulum_gp()
    planner = make_planner(gp, sim, _ac_settings(target="gain", rho=0.3), seed=0)
    ac = RobustActorCritic(planner, hidden=[8], num_envs=2, updates=1, batch_size=4, seed=0)
    s = sim.sample_state_space(3, generator=torch.Generator().manual_seed(0)).double()
    a = torch.tensor([[1.5], [-0.7], [0.2]], dtype=torch.float64)
    nxt, r = ac._atoms(s, a)
    assert nxt.shape == (3, 3, 2) and r.shape == (3, 3)
    torch.testing.assert_close(nxt[:, 0], planner.step_mean(s, a)[0])
    passive = planner.dynamics(s, torch.zeros(3, 1, dtype=torch.float64)).double()  # the box centre: no torque
    change = planner.dynamics(s, a).double() - passive
    change[:, 0] = torch.remainder(change[:, 0] + np.pi, 2 * np.pi) - np.pi
    torch.testing.assert_close(nxt[:, 1], planner.project(passive + 1.3 * change))
    v = torch.rand(3, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    batch = TensorDict({"observation": s.float(), "action": a.float()}, batch_size=[3])
    torch.testing.assert_close(ac._target(r, v, batch).double(), (r + planner.gamma * v).min(-1).values,
                               rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------- scenario CEM (worst rollout over the delta set)
def test_scenario_cem_scores_are_the_worst_member_rollout():
    """Each sequence's score is the min over the 2 ds + 3 members of an explicit rollout (d held fixed)."""
    from torchrl_dr.planners import ModelCEMPolicy

    planner = _planner("delta", 0.5)
    planner.fit(40, 21, torch.Generator().manual_seed(0))
    horizon, rho = 3, 0.5
    cem = ModelCEMPolicy(planner, horizon=horizon, num_candidates=7, top_k=2, iterations=2, scenario_rho=rho)
    g = torch.Generator().manual_seed(3)
    states = torch.rand(4, 1, generator=g, dtype=torch.float64) * 2 - 1
    seqs = torch.rand(4, 7, horizon, 1, generator=g, dtype=torch.float64) * 2 - 1
    got = cem.scores(states, seqs)
    factors = [1.0, 1.0 + rho, 1.0 - rho, 1.0 + rho, 1.0 - rho]  # ds = 1: e_0 and the all-ones direction coincide
    s0, a = states.numpy()[:, None, 0], seqs.numpy()[..., 0]
    member = []
    for f in factors:
        s, ret = np.broadcast_to(s0, a.shape[:2]).copy(), np.zeros(a.shape[:2])
        for t in range(horizon):
            s = np.clip(s + f * 0.2 * a[:, :, t], -1.0, 1.0)
            ret += GAMMA**t * _reward(s)
        v = planner.value(torch.tensor(s.reshape(-1, 1))).numpy().reshape(s.shape)
        member.append(ret + GAMMA**horizon * v)
    np.testing.assert_allclose(got.numpy(), np.min(member, axis=0), rtol=0, atol=1e-12)
    nominal = ModelCEMPolicy(planner, horizon=horizon, num_candidates=7, top_k=2, iterations=2).scores(states, seqs)
    np.testing.assert_allclose(nominal.numpy(), member[0], rtol=0, atol=1e-12)
    assert (got <= nominal + 1e-12).all() and (got < nominal - 1e-6).any()


def test_scenario_cem_acts_in_the_box_deterministically_and_leaves_the_fit_key_alone():
    from torchrl_dr.planners import fit_planner, make_policy
    from torchrl_dr.planners.build import planner_key
    from torchrl_dr.planners.build import acting_key

    from tests.test_robust_planning import _pendulum_gp, _settings

    sim, gp = _pendulum_gp()
    settings = _settings(target="delta", rho=0.3, route="cem")
    scen = {**settings, "cem": {**settings["cem"], "scenario_rho": 0.3}}
    assert planner_key(scen) == planner_key(settings)
    assert acting_key(settings) == {} and acting_key(scen) == {"cem.scenario_rho": 0.3}  # reruns the evaluation
    assert acting_key({**scen, "route": "greedy"}) == {}
    planner, _ = fit_planner(gp, sim, settings, seed=0)
    obs = sim.sample_state_space(4, generator=torch.Generator().manual_seed(1))
    act = make_policy(planner, scen, seed=0)(obs)
    low, high = sim.action_bounds
    assert ((act >= low) & (act <= high)).all() and torch.equal(act, make_policy(planner, scen, 0)(obs))
    assert not torch.equal(act, make_policy(planner, settings, 0)(obs)) and sim.num_queries == 0
    with pytest.raises(ValueError, match=r"scenario_rho must be None or lie in \(0, 1\], got 1.5"):
        make_policy(planner, {**settings, "cem": {**settings["cem"], "scenario_rho": 1.5}}, 0)
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["experiment=smoke", "algo.mvr_rfvi.cem.scenario_rho=1.5"])
    with pytest.raises(ValueError, match=r"algo.mvr_rfvi.cem.scenario_rho=1.5 must be null or lie in \(0, 1\]"):
        validate(cfg)
