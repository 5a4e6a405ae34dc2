"""Robust fitted value iteration (torchrl_dr.planners) against tabular robust value iteration."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_dr.planners import (
    GridValueFunction,
    MLPValueFunction,
    RobustFittedValueIteration,
    action_grid,
    planner_from_gp,
    uniform_state_sampler,
)

GRID = np.linspace(-1.0, 1.0, 21)
ACTIONS = np.array([-1.0, 0.0, 1.0])
OFFSETS = np.array([-0.1, 0.0, 0.1])  # noise atoms sigma z_k, sigma = 0.1
WEIGHTS = np.array([0.25, 0.5, 0.25])
GAMMA = 0.9



# ---------------------------------------------------------------- independent tabular oracle
def _golden_max(fn, lo, hi, iters=200):
    """Vectorised golden-section maximisation of unimodal fn on [lo, hi] (arrays)."""
    g = (math.sqrt(5) - 1) / 2
    a, b = lo.copy(), hi.copy()
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = fn(c), fn(d)
    for _ in range(iters):
        left = fc > fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        c, d = b - g * (b - a), a + g * (b - a)
        fc, fd = fn(c), fn(d)
    return np.maximum(fc, fd)


def _inner_tabular(x, rho, divergence):
    """inf_p E_p[x] over the 3 atoms, x [..., 3] with weights WEIGHTS, by independent means."""
    if divergence == "tv":
        order = np.argsort(x, -1)
        xs = np.take_along_axis(x, order, -1)
        ws = WEIGHTS[order]
        p = ws.copy()
        left = np.full(x.shape[:-1], rho)
        for k in range(x.shape[-1] - 1, 0, -1):
            take = np.minimum(left, p[..., k])
            p[..., k] -= take
            left -= take
        p[..., 0] += rho - left
        return (p * xs).sum(-1)
    if divergence == "kl":
        def dual(la):  # alpha = exp(la)
            al = np.exp(la)[..., None]
            m = x.min(-1, keepdims=True)
            lse = np.log((WEIGHTS * np.exp(-(x - m) / al)).sum(-1)) - m[..., 0] / al[..., 0]
            return -al[..., 0] * lse - al[..., 0] * rho
        best = _golden_max(dual, np.full(x.shape[:-1], -25.0), np.full(x.shape[:-1], 8.0))
        return np.maximum(best, x.min(-1))
    c = math.sqrt(1 + 2 * rho)
    def dual(eta):
        return eta - c * np.sqrt((WEIGHTS * np.maximum(eta[..., None] - x, 0) ** 2).sum(-1))
    lo = x.min(-1)
    return _golden_max(dual, lo, x.max(-1) + 10.0)


def _tabular_rvi(divergence, rho, iterations):
    v = np.zeros_like(GRID)
    mean = np.clip(GRID[:, None] + 0.1 * ACTIONS[None, :], -0.9, 0.9)  # [S, A]
    nxt = mean[..., None] + OFFSETS  # [S, A, 3], on the grid
    idx = np.rint((nxt + 1.0) / 0.1).astype(int)
    reward = 1.0 - nxt**2
    for _ in range(iterations):
        q = _inner_tabular(reward + GAMMA * v[idx], rho, divergence)
        v = q.max(-1)
    return v


# ---------------------------------------------------------------- the planner on the same system
def _planner(divergence, rho, sampler, value_fn):
    return RobustFittedValueIteration(
        dynamics=lambda s, a: (s + 0.1 * a).clamp(-0.9, 0.9),
        noise_std=0.1,
        reward_fn=lambda s, a, s2: 1.0 - s2[..., 0] ** 2,
        reward_bounds=(0.0, 1.0),
        state_sampler=sampler,
        actions=torch.tensor(ACTIONS, dtype=torch.float64)[:, None],
        value_fn=value_fn,
        gamma=GAMMA,
        divergence=divergence,
        rho=rho,
        noise_atoms=torch.tensor([[-1.0], [0.0], [1.0]], dtype=torch.float64),
        atom_weights=torch.tensor(WEIGHTS, dtype=torch.float64),
    )


@pytest.mark.parametrize("divergence,rho", [("tv", 0.2), ("kl", 0.3), ("chi2", 0.3)])
def test_rfvi_matches_tabular_robust_value_iteration(divergence, rho):
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner(divergence, rho, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 21))
    planner.fit(60, 21, torch.Generator().manual_seed(0))
    expected = _tabular_rvi(divergence, rho, 60)
    got = planner.value(nodes).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-6)
    # robustness costs value: the non-robust tabular value is strictly larger somewhere
    nominal = _tabular_rvi("tv", 1e-12, 60)
    assert (nominal - got).max() > 1e-3


def test_rfvi_on_fresh_random_states_approaches_tabular():
    planner = _planner("tv", 0.2, uniform_state_sampler([-1.0], [1.0]), GridValueFunction([-1.0], [1.0], 21))
    planner.fit(60, 400, torch.Generator().manual_seed(1))
    expected = _tabular_rvi("tv", 0.2, 60)
    got = planner.value(torch.tensor(GRID)[:, None]).numpy()
    err = np.abs(got - expected)
    # the averager smooths over one cell: a small bias, largest at the boundary nodes
    assert err.mean() < 0.02 * expected.max(), err
    assert err.max() < 0.08 * expected.max(), err


def test_per_state_action_radius_tensor_is_used():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    const = _planner("tv", 0.2, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 21))
    const.fit(30, 21, torch.Generator().manual_seed(0))
    per = _planner("tv", lambda s, a: torch.full(s.shape[:-1], 0.2, dtype=torch.float64), lambda n, g: nodes,
                   GridValueFunction([-1.0], [1.0], 21))
    per.fit(30, 21, torch.Generator().manual_seed(0))
    assert torch.allclose(const.value(nodes), per.value(nodes))
    # a radius larger where s > 0 lowers values there only
    hetero = _planner("tv", lambda s, a: torch.where(s[..., 0] > 0.5, 0.6, 0.2).to(torch.float64),
                      lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 21))
    hetero.fit(30, 21, torch.Generator().manual_seed(0))
    diff = const.value(nodes) - hetero.value(nodes)
    assert diff.max() > 1e-3 and (diff >= -1e-9).all()


def test_grid_value_interpolation_and_periodic_wrap():
    v = GridValueFunction([-math.pi, -1.0], [math.pi, 1.0], [8, 3], periodic_dims=(0,))
    nodes = v.nodes()
    target = torch.cos(nodes[:, 0]) + nodes[:, 1]
    v.fit(nodes, target)
    assert torch.allclose(v(nodes), target, atol=1e-8)
    # periodic: theta and theta + 2 pi give the same value; a midpoint is the average
    s = torch.tensor([[0.3, 0.2]], dtype=torch.float64)
    assert torch.allclose(v(s), v(s + torch.tensor([2 * math.pi, 0.0])))
    mid = torch.tensor([[nodes[0, 0] + math.pi / 8, -1.0]], dtype=torch.float64)
    assert float(v(mid)) == pytest.approx(0.5 * (math.cos(nodes[0, 0]) + math.cos(nodes[0, 0] + math.pi / 4)) - 1.0)


def test_policy_is_greedy_and_tensordict_compatible():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("tv", 0.2, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 21))
    planner.fit(40, 21, torch.Generator().manual_seed(0))
    pol = TensorDictModule(planner.policy(), in_keys=["observation"], out_keys=["action"])
    td = pol(TensorDict({"observation": torch.tensor([[-0.8], [0.8], [0.0]])}, batch_size=[3]))
    act = td["action"][:, 0]
    assert act[0] == 1.0 and act[1] == -1.0  # steer towards 0, where reward is highest
    assert td["action"].dtype == torch.float32


def test_mlp_value_fits_and_is_deterministic():
    s = torch.linspace(-1, 1, 200, dtype=torch.float64)[:, None]
    y = 1 - s[:, 0] ** 2
    a = MLPValueFunction([-1.0], [1.0], hidden=(32,), epochs=200, seed=3, lr=1e-2)
    b = MLPValueFunction([-1.0], [1.0], hidden=(32,), epochs=200, seed=3, lr=1e-2)
    a.fit(s, y)
    b.fit(s, y)
    assert torch.equal(a(s), b(s))
    assert float((a(s) - y).abs().max()) < 0.1


def test_bad_input_raises():
    nodes = torch.zeros(3, 1, dtype=torch.float64)
    with pytest.raises(ValueError, match="gamma"):
        RobustFittedValueIteration(lambda s, a: s, 0.1, lambda s, a, s2: s2[..., 0], (0, 1), lambda n, g: nodes,
                                   torch.zeros(2, 1), GridValueFunction([-1.0], [1.0], 3), gamma=1.0)
    with pytest.raises(ValueError, match="rho"):
        _planner("kl", -1.0, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 3))
    with pytest.raises(ValueError, match="reward_bounds"):
        RobustFittedValueIteration(lambda s, a: s, 0.1, lambda s, a, s2: s2[..., 0], (1, 1), lambda n, g: nodes,
                                   torch.zeros(2, 1), GridValueFunction([-1.0], [1.0], 3))
    with pytest.raises(ValueError, match="targets"):
        GridValueFunction([-1.0], [1.0], 3).fit(nodes, torch.full((3,), math.nan))
    with pytest.raises(ValueError, match="num"):
        action_grid([-1.0], [1.0], 1)
    planner = _planner("tv", 0.2, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 3))
    with pytest.raises(ValueError, match=r"rho for 'tv' must be finite and lie in \(0, 1\]"):
        _planner("tv", 1.5, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 3))
    with pytest.raises(ValueError, match="NaN or inf"):
        planner.q_values(torch.tensor([[math.inf]], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"states must be a tensor \[M, ds\]"):
        planner.q_values(torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="noise must have shape"):
        planner.q_values(nodes, noise=torch.zeros(3, 1, 4, 1, dtype=torch.float64))


def test_planner_from_gp_on_pendulum_runs_and_is_seeded():
    from torchrl_dr.envs import make_simulator
    from torchrl_dr.models import GPDynamicsModel

    sim = make_simulator("pendulum")
    gp = GPDynamicsModel.from_simulator(sim)
    g = torch.Generator().manual_seed(0)
    lo, hi = sim.state_bounds
    s = lo + (hi - lo) * torch.rand(30, 2, generator=g, dtype=lo.dtype)
    a = (torch.rand(30, 1, generator=g, dtype=lo.dtype) * 4 - 2)
    gp.add_transitions(s, a, sim.query(s, a))

    def run():
        vf = GridValueFunction(lo, hi, [9, 9], periodic_dims=sim.angle_dims)
        planner = planner_from_gp(gp, sim, vf, num_actions=3, gamma=0.9, divergence="kl", rho=0.1, num_samples=4)
        hist = planner.fit(3, 64, torch.Generator().manual_seed(1))
        return planner, hist

    p1, h1 = run()
    p2, h2 = run()
    assert h1.mean_value == h2.mean_value
    obs = sim.sample_initial_state(4, generator=torch.Generator().manual_seed(2))
    act = p1.policy(num_samples=4)(obs)
    assert act.shape == (4, 1) and ((act >= -2) & (act <= 2)).all()
    assert all(0.0 <= v <= 1.0 / (1 - 0.9) for v in h1.mean_value)


# ---------------------------------------------------------------- targets of the planners package
def _tabular_tv_over_s(rho, gamma, iterations):
    """Tabular robust VI for the TV set over the whole (finite) state space: reward of the nominal
    transition; the adversary takes mass rho off the highest next-state values and puts it on
    argmin_S V (a primal greedy solve, independent of the dual code)."""
    v = np.zeros_like(GRID)
    mean = np.clip(GRID[:, None] + 0.1 * ACTIONS[None, :], -0.9, 0.9)
    nxt = mean[..., None] + OFFSETS
    idx = np.rint((nxt + 1.0) / 0.1).astype(int)
    reward = ((1.0 - nxt**2) * WEIGHTS).sum(-1)
    for _ in range(iterations):
        x = v[idx]  # [S, A, 3]
        order = np.argsort(-x, -1)  # highest first
        xs, p = np.take_along_axis(x, order, -1), WEIGHTS[order].copy()
        left = np.full(x.shape[:-1], rho)
        for k in range(3):
            take = np.minimum(left, p[..., k])
            p[..., k] -= take
            left -= take
        cont = (p * xs).sum(-1) + rho * v.min()
        q = reward + gamma * cont
        v = q.max(-1)
    return v


def test_tv_over_s_target_matches_tabular():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("tv", 0.3, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 21))
    planner.target = "tv_s"
    planner.fit(60, 21, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(planner.value(nodes).numpy(), _tabular_tv_over_s(0.3, GAMMA, 60), atol=1e-6)
    assert planner.floor == pytest.approx(float(planner.value(nodes).min()))


def test_r_contamination_identity_tv_over_s_is_nominal_at_shorter_discount():
    """On deterministic dynamics, TV over S at rho = nominal VI at gamma (1 - rho), shifted by
    c = gamma rho min W / (1 - gamma); the greedy policies coincide."""
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    det = dict(noise_atoms=torch.zeros(1, 1, dtype=torch.float64), atom_weights=torch.ones(1, dtype=torch.float64))
    rho, gamma = 0.4, 0.9

    def planner(target, g):
        return RobustFittedValueIteration(
            dynamics=lambda s, a: (s + 0.1 * a).clamp(-0.9, 0.9), noise_std=0.0,
            reward_fn=lambda s, a, s2: 1.0 - s2[..., 0] ** 2, reward_bounds=(0.0, 1.0),
            state_sampler=lambda n, gen: nodes, actions=torch.tensor(ACTIONS, dtype=torch.float64)[:, None],
            value_fn=GridValueFunction([-1.0], [1.0], 21), gamma=g, rho=rho, target=target, **det)

    robust, nominal = planner("tv_s", gamma), planner("nominal", gamma * (1 - rho))
    robust.fit(300, 21, torch.Generator().manual_seed(0))
    nominal.fit(300, 21, torch.Generator().manual_seed(0))
    w = nominal.value(nodes)
    c = gamma * rho * float(w.min()) / (1 - gamma)
    torch.testing.assert_close(robust.value(nodes), w + c, atol=1e-8, rtol=0)
    assert torch.equal(robust.policy()(nodes), nominal.policy()(nodes))


def test_mlp_value_path_matches_tabular_robust_vi():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    vf = MLPValueFunction([-1.0], [1.0], hidden=(64, 64), epochs=60, batch_size=21, lr=3e-3, seed=0)
    planner = _planner("kl", 0.3, lambda n, g: nodes, vf)
    planner.fit(25, 21, torch.Generator().manual_seed(0))
    expected = _tabular_rvi("kl", 0.3, 25)
    err = np.abs(planner.value(nodes).numpy() - expected)
    assert err.max() < 0.03 * expected.max(), err


def test_mlp_value_with_angles_has_the_right_width_and_is_continuous_across_pi():
    """Reacher-like 8-D state with 2 angles: ds + 2 inputs (a regression: it used to build ds + 2 but feed ds + 4)."""
    lo, hi = [-math.pi, -math.pi] + [-1.0] * 6, [math.pi, math.pi] + [1.0] * 6
    vf = MLPValueFunction(lo, hi, angle_dims=(0, 1), hidden=(16,), seed=0)
    s = torch.zeros(5, 8, dtype=torch.float64)
    assert vf.features(s).shape == (5, 10) and vf(s).shape == (5,)
    vf.fit(torch.rand(64, 8, dtype=torch.float64), torch.rand(64, dtype=torch.float64))
    a = torch.zeros(1, 8, dtype=torch.float64)
    a[0, 0] = math.pi - 1e-7
    b = a.clone()
    b[0, 0] = -math.pi + 1e-7
    assert float((vf(a) - vf(b)).abs()) < 1e-4


def _pendulum_gp(n=30):
    from torchrl_dr.envs import make_simulator
    from torchrl_dr.models import GPDynamicsModel

    sim = make_simulator("pendulum")
    gp = GPDynamicsModel.from_simulator(sim)
    g = torch.Generator().manual_seed(0)
    lo, hi = sim.state_bounds
    s = lo + (hi - lo) * torch.rand(n, 2, generator=g, dtype=lo.dtype)
    a = torch.rand(n, 1, generator=g, dtype=lo.dtype) * 4 - 2
    gp.add_transitions(s, a, sim.query(s, a))
    sim.reset_num_queries()
    return sim, gp


def _settings(**kw):
    from omegaconf import OmegaConf

    from torchrl_dr.config import PlannerConfig

    base = OmegaConf.to_container(OmegaConf.structured(PlannerConfig(
        grid_points=[7], iterations=4, states_per_iteration=48, num_samples=4, num_actions=3, floor_states=64,
        price_episodes=2, checkpoint_every=1)))
    base["cem"].update(horizon=3, num_candidates=8, top_k=2, iterations=2)
    base.update(kw)
    return base


@pytest.mark.parametrize("route", ["greedy", "cem"])
def test_planner_policies_act_in_the_box_and_are_deterministic(route):
    from torchrl_dr.planners import fit_planner, make_policy

    sim, gp = _pendulum_gp()
    planner, _ = fit_planner(gp, sim, _settings(route=route), seed=0)
    obs = sim.sample_state_space(16, generator=torch.Generator().manual_seed(3))
    pol_a = make_policy(planner, _settings(route=route), seed=0)
    pol_b = make_policy(planner, _settings(route=route), seed=0)
    act = pol_a(obs)
    low, high = sim.action_bounds
    assert act.shape == (16, 1) and ((act >= low) & (act <= high)).all()
    assert torch.equal(act, pol_a(obs)) and torch.equal(act, pol_b(obs))
    assert sim.num_queries == 0


@pytest.mark.parametrize("kw", [dict(target="tv_s", rho=0.2), dict(epistemic_beta=2.0, policy_state_fraction=0.5,
                                                                     policy_refresh_every=3, policy_rollouts=2),
                                dict(value="mlp", mlp_hidden=[16], mlp_epochs=1)])
def test_killed_planner_fit_resumes_bit_identically(tmp_path, kw):
    from torchrl_dr.planners import fit_planner

    sim, gp = _pendulum_gp()
    full, _ = fit_planner(gp, sim, _settings(**kw), seed=1)

    class Killed(Exception):
        pass

    from torchrl_dr.planners import fvi as fvi_mod

    real_fit = fvi_mod.RobustFittedValueIteration.fit

    def dying_fit(self, *args, callback=None, **kwargs):
        def die(it, _):
            if it == 2:
                raise Killed
        return real_fit(self, *args, callback=die, **kwargs)

    fvi_mod.RobustFittedValueIteration.fit = dying_fit
    try:
        with pytest.raises(Killed):
            fit_planner(gp, sim, _settings(**kw), seed=1, work_dir=tmp_path)
    finally:
        fvi_mod.RobustFittedValueIteration.fit = real_fit
    assert (tmp_path / "fit_main.pt").exists()
    resumed, _ = fit_planner(gp, sim, _settings(**kw), seed=1, work_dir=tmp_path)
    s = sim.sample_state_space(100, generator=torch.Generator().manual_seed(0))
    assert torch.equal(full.value(s), resumed.value(s))


def test_price_rule_picks_the_largest_radius_within_the_price(tmp_path):
    from torchrl_dr.planners import fit_planner, load_planner, save_planner

    sim, gp = _pendulum_gp()
    settings = _settings(radius_rule="price", radius_grid=[0.05, 0.5, 5.0], price_fraction=0.2)
    planner, info = fit_planner(gp, sim, settings, seed=0)
    ok = [float(r) for r, ret in info["model_returns"].items() if ret >= info["threshold"]]
    assert info["rho"] == (max(ok) if ok else 0.05)
    assert info["threshold"] == pytest.approx(info["nominal_model_return"] - 0.2 * abs(info["nominal_model_return"]))
    save_planner(planner, info, tmp_path)
    again, policy = load_planner(gp, sim, settings, 0, tmp_path)
    assert again.rho == info["rho"]
    obs = sim.sample_state_space(8, generator=torch.Generator().manual_seed(0))
    assert torch.equal(planner.value(obs), again.value(obs))


def test_calibrated_radius_rule_is_per_state_action():
    from torchrl_dr.planners import make_planner

    sim, gp = _pendulum_gp()
    planner = make_planner(gp, sim, _settings(radius_rule="calibrated"), seed=0)
    s = sim.sample_state_space(32, generator=torch.Generator().manual_seed(0))
    r = planner.rho(s[:, None, :].expand(32, 3, 2), planner.actions[None].expand(32, 3, 1))
    assert r.shape == (32, 3) and (r > 0).all() and r.std() > 0
    planner.fit(2, 32, torch.Generator().manual_seed(0))


def test_tv_over_s_target_is_the_exact_tv_ball_with_the_floor_as_an_atom():
    """With spread atoms the TV-over-S value moves mass rho off the highest atoms onto m: below the
    R-contamination form (1 - rho) E[V] + rho m, and equal to the dual over atoms + {argmin_S V}."""
    from torchrl_dr.objectives import worst_case_expectation

    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    planner = _planner("tv", 0.3, lambda n, g: nodes, GridValueFunction([-1.0], [1.0], 21))
    planner.fit(30, 21, torch.Generator().manual_seed(0))
    planner.target = "tv_s"
    planner.update_floor()
    q = planner.q_values(nodes)
    mean = planner.dynamics(nodes[:, None, :].expand(21, 3, 1), planner.actions[None].expand(21, 3, 1))
    nxt = mean[:, :, None, :] + 0.1 * planner.noise_atoms
    w = planner.atom_weights
    v = planner.value(nxt)
    r = (1.0 - nxt[..., 0] ** 2) @ w
    atoms = torch.cat([v, torch.full((21, 3, 1), planner.floor, dtype=torch.float64)], -1)
    exact = r + GAMMA * worst_case_expectation(atoms, 0.3, "tv", weights=torch.cat([w, torch.zeros(1, dtype=w.dtype)]))
    torch.testing.assert_close(q, exact)
    contamination = r + GAMMA * ((1 - 0.3) * (v @ w) + 0.3 * planner.floor)
    assert (q <= contamination + 1e-12).all() and (contamination - q).max() > 1e-4


def test_epistemic_widening_is_rejected_outside_the_k_sample_target():
    nodes = torch.tensor(GRID, dtype=torch.float64)[:, None]
    with pytest.raises(ValueError, match="K-sample set only"):
        RobustFittedValueIteration(lambda s, a: s, 0.1, lambda s, a, s2: s2[..., 0], (0, 1), lambda n, g: nodes,
                                   torch.zeros(2, 1), GridValueFunction([-1.0], [1.0], 3), target="tv_s", rho=0.2,
                                   epistemic_std=lambda s, a, return_mean=False: s, epistemic_beta=1.0)


def _ac_settings(**kw):
    s = _settings(route="actor_critic", **kw)
    s["actor_critic"].update(updates=24, num_envs=4, updates_per_round=2, batch_size=16, init_random_transitions=16,
                             log_every=8, hidden=[16, 16], checkpoint_every=8)
    s["price_episodes"] = 2
    return s


@pytest.mark.parametrize("kw", [dict(), dict(target="tv_s", rho=0.2), dict(robust=False)])
def test_actor_critic_route_acts_in_the_box_deterministically_and_reloads(tmp_path, kw):
    from torchrl_dr.planners import fit_planner, load_planner, make_policy, save_planner

    sim, gp = _pendulum_gp()
    settings = _ac_settings(**kw)
    planner, info = fit_planner(gp, sim, settings, seed=0)
    again, _ = fit_planner(gp, sim, settings, seed=0)
    obs = sim.sample_state_space(16, generator=torch.Generator().manual_seed(3))
    act = make_policy(planner, settings, 0)(obs)
    low, high = sim.action_bounds
    assert act.shape == (16, 1) and ((act >= low) & (act <= high)).all()
    assert torch.equal(act, make_policy(again, settings, 0)(obs))  # same seed, same networks
    assert sim.num_queries == 0 and math.isfinite(info["final_mean_target"])
    save_planner(planner, info, tmp_path)
    _, loaded = load_planner(gp, sim, settings, 0, tmp_path)
    assert torch.equal(act, loaded(obs))
    other, _ = fit_planner(gp, sim, settings, seed=1)
    assert not torch.equal(act, make_policy(other, settings, 0)(obs))


def test_killed_actor_critic_fit_resumes_bit_identically(tmp_path):
    from torchrl_dr.planners import actor_critic as ac_mod
    from torchrl_dr.planners import fit_planner, make_policy

    sim, gp = _pendulum_gp()
    settings = _ac_settings(target="tv_s", rho=0.2)
    full, _ = fit_planner(gp, sim, settings, seed=1)

    class Killed(Exception):
        pass

    real = ac_mod.save_atomic
    calls = []

    def dying_save(state, path):
        real(state, path)
        calls.append(path)
        if len(calls) == 2:  # killed right after the second checkpoint (update 16 of 24)
            raise Killed

    ac_mod.save_atomic = dying_save
    try:
        with pytest.raises(Killed):
            fit_planner(gp, sim, settings, seed=1, work_dir=tmp_path)
    finally:
        ac_mod.save_atomic = real
    assert (tmp_path / "ac_main.pt").exists()
    resumed, _ = fit_planner(gp, sim, settings, seed=1, work_dir=tmp_path)
    s = sim.sample_state_space(32, generator=torch.Generator().manual_seed(0))
    assert torch.equal(make_policy(full, settings, 1)(s), make_policy(resumed, settings, 1)(s))
    for key, value in full.actor_critic.loss.state_dict().items():
        assert torch.equal(value, resumed.actor_critic.loss.state_dict()[key]), key


@pytest.mark.parametrize("kw", [dict(divergence="kl", rho=0.3), dict(divergence="chi2", rho=0.5),
                                dict(divergence="tv", rho=0.25), dict(target="tv_s", rho=0.25), dict(robust=False)])
def test_actor_critic_critic_target_is_the_planners_exact_robust_target(kw):
    """The critic target of a batch equals the exact dual over its K atoms (brute force for TV over S)."""
    from torchrl_dr.objectives import worst_case_expectation
    from torchrl_dr.planners import make_planner
    from torchrl_dr.planners.actor_critic import RobustActorCritic

    sim, gp = _pendulum_gp()
    planner = make_planner(gp, sim, _ac_settings(**kw), seed=0)
    ac = RobustActorCritic(planner, hidden=[8], num_envs=2, updates=1, batch_size=4, seed=0)
    g = torch.Generator().manual_seed(0)
    r = torch.rand(5, 4, generator=g, dtype=torch.float64)
    v = 10 * torch.rand(5, 4, generator=g, dtype=torch.float64)
    ac.floor = 0.5
    from tensordict import TensorDict

    batch = TensorDict({"observation": torch.zeros(5, 2), "action": torch.zeros(5, 1)}, batch_size=[5])
    y = ac._target(r, v, batch).double()
    gamma = planner.gamma
    nominal = (r + gamma * v).mean(-1)
    if kw.get("robust", True) is False:
        torch.testing.assert_close(y, nominal, rtol=1e-6, atol=1e-5)
        return
    if kw.get("target") == "tv_s":
        # mass rho leaves the highest atoms onto m: brute force by sorting
        rho = kw["rho"]
        w = torch.full((4,), 0.25, dtype=torch.float64)
        want = []
        for row in range(5):
            vals, idx = v[row].sort(descending=True)
            left, ww = rho, w[idx].clone()
            for i in range(4):
                take = min(left, float(ww[i]))
                ww[i] -= take
                left -= take
            want.append(r[row].mean() + gamma * (float((ww * vals).sum()) + rho * ac.floor))
        torch.testing.assert_close(y, torch.tensor(want, dtype=torch.float64), rtol=1e-6, atol=1e-5)
        lowest = r.mean(-1) + gamma * v.min(-1).values.clamp_max(ac.floor)
        assert (y <= nominal + 1e-5).all() and (y >= lowest - 1e-5).all()
        return
    else:
        want = worst_case_expectation(r + gamma * v, kw["rho"], kw["divergence"])
        torch.testing.assert_close(y, want, rtol=1e-6, atol=1e-5)
    assert (y <= nominal + 1e-5).all() and (y >= (r + gamma * v).min(-1).values - 1e-5).all()


def test_actor_critic_settings_enter_the_key_only_on_their_route():
    from torchrl_dr.planners.build import planner_key

    greedy, ac = _settings(route="greedy"), _ac_settings()
    changed = dict(greedy, actor_critic=dict(greedy["actor_critic"], updates=7))
    assert planner_key(greedy) == planner_key(changed) and "actor_critic" not in planner_key(greedy)
    assert planner_key(ac) != planner_key(dict(ac, actor_critic=dict(ac["actor_critic"], updates=7)))
    assert planner_key(ac) == planner_key(dict(ac, actor_critic=dict(ac["actor_critic"], checkpoint_every=3)))
