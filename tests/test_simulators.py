"""Tests of the analytic simulators (Pendulum, Cartpole) and the shared Simulator contract (all three)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from torchrl_dr.angles import wrap_angle
from torchrl_dr.envs import make_simulator
from torchrl_dr.registry import system_names


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ----------------------------------------------------------------------------- pendulum
def test_pendulum_hand_computed_step():
    sim = make_simulator("pendulum", dtype=torch.float64)
    s = torch.tensor([0.3, -0.5], dtype=torch.float64)
    a = torch.tensor([1.2], dtype=torch.float64)
    g, m, l, dt = 10.0, 1.0, 1.0, 0.05
    thd = -0.5 + (3 * g / (2 * l) * math.sin(0.3) + 3 * 1.2 / (m * l**2)) * dt
    th = 0.3 + thd * dt
    out = sim.query(s, a)
    torch.testing.assert_close(out, torch.tensor([th, thd], dtype=torch.float64))
    r = sim.reward(s, a, out)
    assert r.shape == ()
    assert r.item() == pytest.approx(-(th**2 + 0.1 * thd**2 + 0.001 * 1.2**2))


def test_pendulum_position_uses_unclipped_speed_and_wraps():
    sim = make_simulator("pendulum", dtype=torch.float64)
    s = torch.tensor([3.0, 7.9], dtype=torch.float64)
    a = torch.tensor([2.0], dtype=torch.float64)
    thd = 7.9 + (15.0 * math.sin(3.0) + 3 * 2.0) * 0.05  # > 8
    assert thd > 8
    th = 3.0 + thd * 0.05
    out = sim.query(s, a)
    assert out[1].item() == pytest.approx(8.0)
    assert out[0].item() == pytest.approx(math.remainder(th, 2 * math.pi))
    assert -math.pi <= out[0].item() < math.pi


def test_pendulum_matches_gymnasium_where_speed_unclipped():
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    sim = make_simulator("pendulum", dtype=torch.float64)
    rng = np.random.default_rng(0)
    states = np.stack([rng.uniform(-np.pi, np.pi, 200), rng.uniform(-8, 8, 200)], -1)
    actions = rng.uniform(-2.5, 2.5, (200, 1))  # some outside the box: both clip
    ours = sim.query(torch.as_tensor(states), torch.as_tensor(actions)).numpy()
    compared = 0
    for i in range(200):
        env.state = states[i].copy()
        env.step(actions[i].astype(np.float32))
        th, thd = env.state
        if abs(thd) >= 8.0 - 1e-6:
            continue
        compared += 1
        np.testing.assert_allclose(ours[i, 1], thd, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ours[i, 0], math.remainder(th, 2 * math.pi), rtol=1e-5, atol=1e-5)
    assert compared > 100


def test_longer_pendulum_swings_slower():
    nominal = make_simulator("pendulum")
    longer = nominal.perturbed("l", 0.5)
    assert longer.params["l"] == pytest.approx(1.5)
    s = torch.tensor([0.5, 0.0])
    a = torch.zeros(1)
    assert abs(longer.query(s, a)[1]) < abs(nominal.query(s, a)[1])
    # ratio of angular accelerations from rest without torque is l_nominal / l_longer
    ratio = longer.query(s, a)[1] / nominal.query(s, a)[1]
    assert ratio.item() == pytest.approx(1.0 / 1.5, rel=1e-5)


# ----------------------------------------------------------------------------- cartpole
def _cartpole_oracle(s, a, fm=10.0, g=9.82, mc=0.5, mp=0.5, l=0.6, b=0.1, dt=0.1):
    x, xd, th, thd = s
    F = fm * a
    M = mc + mp
    sn, c = math.sin(th), math.cos(th)
    xdd = (-2 * mp * l * thd**2 * sn + 3 * mp * g * sn * c + 4 * F - 4 * b * xd) / (4 * M - 3 * mp * c**2)
    thdd = (-3 * mp * l * thd**2 * sn * c + 6 * M * g * sn + 6 * (F - b * xd) * c) / (4 * l * M - 3 * mp * l * c**2)
    return [x + xd * dt, xd + xdd * dt, (th + thd * dt + math.pi) % (2 * math.pi) - math.pi, thd + thdd * dt]


@pytest.mark.parametrize(
    "s,a", [((0.5, -1.0, 2.5, 3.0), 0.7), ((-2.0, 4.0, -0.4, -10.0), -1.0), ((0.0, 0.0, math.pi, 0.0), 0.2)]
)
def test_cartpole_hand_computed_step(s, a):
    sim = make_simulator("cartpole", dtype=torch.float64)
    out = sim.query(torch.tensor(s, dtype=torch.float64), torch.tensor([a], dtype=torch.float64))
    torch.testing.assert_close(out, torch.tensor(_cartpole_oracle(s, a), dtype=torch.float64))


def test_cartpole_perturbed_constants_enter_the_physics():
    s, a = (0.3, 0.5, 1.0, -2.0), 0.4
    sim = make_simulator("cartpole", dtype=torch.float64)
    for knob, kw in [
        ("force_mag", "fm"), ("g", "g"), ("mass_cart", "mc"), ("mass_pole", "mp"),
        ("pole_length", "l"), ("friction", "b"), ("dt", "dt"),
    ]:
        pert = sim.perturbed(knob, 0.3)
        value = sim.params[knob] * 1.3
        out = pert.query(torch.tensor(s, dtype=torch.float64), torch.tensor([a], dtype=torch.float64))
        expected = torch.tensor(_cartpole_oracle(s, a, **{kw: value}), dtype=torch.float64)
        torch.testing.assert_close(out, expected, msg=knob)
        assert not torch.allclose(out, sim.query(torch.tensor(s, dtype=torch.float64), torch.tensor([a], dtype=torch.float64)))


def test_cartpole_longer_pole_falls_slower():
    sim = make_simulator("cartpole")
    longer = sim.perturbed("pole_length", 0.5)
    s = torch.tensor([0.0, 0.0, 0.3, 0.0])
    a = torch.zeros(1)
    assert abs(longer.query(s, a)[3]) < abs(sim.query(s, a)[3])


def test_cartpole_reward():
    sim = make_simulator("cartpole", dtype=torch.float64)
    s = torch.zeros(4, dtype=torch.float64)
    a = torch.zeros(1, dtype=torch.float64)
    upright = torch.zeros(4, dtype=torch.float64)
    assert sim.reward(s, a, upright).item() == pytest.approx(0.0)
    down = torch.tensor([0.2, 1.0, math.pi, 0.0], dtype=torch.float64)
    l = 0.6
    d2 = (0.2 + l * math.sin(math.pi)) ** 2 + (l * math.cos(math.pi) - l) ** 2
    assert sim.reward(s, a, down).item() == pytest.approx(-(1 - math.exp(-0.5 * d2 / 0.25**2)))


# ----------------------------------------------------------------------------- contract
@pytest.mark.parametrize("name", system_names())
def test_batch_shapes_and_counting(name):
    sim = make_simulator(name)
    for shape in [(), (5,), (3, 4)]:
        s = sim.sample_initial_state(shape, generator=_gen())
        a = torch.zeros(*shape, sim.action_dim)
        before = sim.num_queries
        out = sim.query(s, a)
        assert out.shape == (*shape, sim.state_dim)
        assert out.dtype == torch.float32
        assert sim.num_queries - before == math.prod(shape)
        assert sim.reward(s, a, out).shape == shape
    # batched result equals elementwise result
    s = sim.sample_initial_state(6, generator=_gen(1))
    lo, hi = sim.action_bounds
    a = lo + (hi - lo) * torch.rand(6, sim.action_dim, generator=_gen(2))
    batched = sim.query(s, a)
    single = torch.stack([sim.query(s[i], a[i]) for i in range(6)])
    torch.testing.assert_close(batched, single)
    fresh = sim.with_params()
    assert fresh.num_queries == 0


@pytest.mark.parametrize("name", system_names())
def test_dtype_preserved(name):
    sim = make_simulator(name)
    s = sim.sample_initial_state(3, generator=_gen()).double()
    out = sim.query(s, torch.zeros(3, sim.action_dim))
    assert out.dtype == torch.float64


@pytest.mark.parametrize("name", system_names())
def test_bad_inputs(name):
    sim = make_simulator(name)
    s = sim.sample_initial_state(2, generator=_gen())
    a = torch.zeros(2, sim.action_dim)
    bad = s.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="state"):
        sim.query(bad, a)
    bad_a = a.clone()
    bad_a[1, 0] = float("inf")
    with pytest.raises(ValueError, match="action"):
        sim.query(s, bad_a)
    with pytest.raises(ValueError, match=rf"trailing dimension {sim.state_dim}.*got {sim.state_dim + 1}"):
        sim.query(torch.zeros(2, sim.state_dim + 1), a)
    with pytest.raises(ValueError, match=rf"trailing dimension {sim.action_dim}.*got {sim.action_dim + 1}"):
        sim.query(s, torch.zeros(2, sim.action_dim + 1))
    with pytest.raises(ValueError, match="valid parameters"):
        sim.with_params(not_a_knob=1.0)
    with pytest.raises(ValueError, match="valid parameters"):
        make_simulator(name, not_a_knob=1.0)
    with pytest.raises(ValueError, match="unknown simulator"):
        make_simulator("acrobot")
    assert sim.num_queries == 0  # failed queries are not counted


@pytest.mark.parametrize("name,knob", [
        ("pendulum", "m"),
        ("pendulum", "l"),
        ("pendulum", "dt"),
        ("cartpole", "mass_cart"),
        ("cartpole", "mass_pole"),
        ("cartpole", "pole_length"),
        ("cartpole", "dt"),
        ("reacher", "mass_body0"),
        ("reacher", "mass_fingertip"),
        ("reacher", "dt"),
    ],)
def test_nonphysical_values_raise(name, knob):
    sim = make_simulator(name)
    for value in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=knob):
            sim.with_params(**{knob: value})
    with pytest.raises(ValueError, match=knob):
        sim.perturbed(knob, -1.0)


@pytest.mark.parametrize("name", system_names())
def test_actions_clipped(name):
    sim = make_simulator(name)
    s = sim.sample_initial_state(4, generator=_gen())
    lo, hi = sim.action_bounds
    big = (hi * 10).expand(4, -1)
    torch.testing.assert_close(sim.query(s, big), sim.query(s, hi.expand(4, -1)))
    torch.testing.assert_close(sim.query(s, -big), sim.query(s, lo.expand(4, -1)))


@pytest.mark.parametrize("name", system_names())
def test_noise_seeded_and_scaled(name):
    sim = make_simulator(name, noise_std=0.1)
    det = make_simulator(name)
    s = sim.sample_initial_state(2000, generator=_gen())
    a = torch.zeros(2000, sim.action_dim)
    out1 = sim.query(s, a, generator=_gen(5))
    out2 = sim.query(s, a, generator=_gen(5))
    torch.testing.assert_close(out1, out2)
    diff = out1 - det.query(s, a)
    non_angle = [i for i in range(sim.state_dim) if i not in sim.angle_dims]
    std = diff[:, non_angle].std()
    assert 0.09 < std.item() < 0.11


@pytest.mark.parametrize("name", system_names())
def test_bounds_and_initial_states(name):
    sim = make_simulator(name)
    lo, hi = sim.state_bounds
    assert lo.shape == hi.shape == (sim.state_dim,)
    assert (lo < hi).all()
    alo, ahi = sim.action_bounds
    assert alo.shape == (sim.action_dim,)
    rmin, rmax = sim.reward_bounds
    assert rmin < rmax
    s = sim.sample_initial_state(500, generator=_gen(3))
    assert s.shape == (500, sim.state_dim)
    assert ((s >= lo) & (s <= hi)).all()
    torch.testing.assert_close(s, sim.sample_initial_state(500, generator=_gen(3)))
    # rewards of random in-box transitions stay inside reward_bounds
    x = lo + (hi - lo) * torch.rand(500, sim.state_dim, generator=_gen(4))
    a = alo + (ahi - alo) * torch.rand(500, sim.action_dim, generator=_gen(5))
    r = sim.reward(x, a, sim.query(x, a))
    assert (r >= rmin).all() and (r <= rmax).all()
    for d in sim.angle_dims:
        assert lo[d] == pytest.approx(-math.pi) and hi[d] == pytest.approx(math.pi)


def test_wrap_angle():
    x = torch.tensor([0.0, math.pi + 0.1, -math.pi - 0.1, 7 * math.pi])
    out = wrap_angle(x)
    torch.testing.assert_close(torch.cos(out), torch.cos(x))
    assert ((out >= -math.pi) & (out < math.pi)).all()


def test_leading_shapes_broadcast_and_mismatch():
    sim = make_simulator("cartpole")
    s = sim.sample_initial_state((3, 4), generator=_gen())
    a = torch.linspace(-1, 1, 4).unsqueeze(-1)
    out = sim.query(s, a)
    assert out.shape == (3, 4, 4) and sim.num_queries == 12
    torch.testing.assert_close(out[2], sim.query(s[2], a))
    with pytest.raises(ValueError, match="do not broadcast"):
        sim.query(s, torch.zeros(5, 1))
    with pytest.raises(ValueError, match="floating"):
        sim.query(torch.zeros(4, dtype=torch.int64), torch.zeros(1))
    with pytest.raises(ValueError, match="n must be"):
        sim.sample_initial_state(-1)
    with pytest.raises(ValueError, match="noise_std"):
        make_simulator("cartpole", noise_std=-0.1)
