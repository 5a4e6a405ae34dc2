"""Reacher (MuJoCo) simulator against gymnasium's Reacher-v5 and MuJoCo physics."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

from torchrl_dr.envs import make_simulator


@pytest.fixture(scope="module")
def gym_env():
    env = gym.make("Reacher-v5").unwrapped
    env.reset(seed=0)
    yield env
    env.close()


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    qpos = np.stack(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.9, 2.9, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n)],
        -1,
    )
    qvel = np.concatenate([rng.uniform(-20, 20, (n, 2)), np.zeros((n, 2))], -1)
    return qpos, qvel


def _gym_step(env, qpos, qvel, action):
    env.set_state(qpos, qvel)
    env.data.qacc_warmstart[:] = 0.0  # the simulator's queries start the solver cold
    obs, *_ = env.step(action)
    mujoco.mj_kinematics(env.model, env.data)  # fingertip at the final qpos (obs uses an RK4 stage)
    tip = (env.get_body_com("fingertip") - env.get_body_com("target"))[:2]
    qp = env.data.qpos.copy()
    qp[:2] = (qp[:2] + np.pi) % (2 * np.pi) - np.pi
    return np.concatenate([qp, env.data.qvel[:2], tip]), obs


def _compare(sim, env, n=40, seed=0, obs_tip_atol=1e-3):
    rng = np.random.default_rng(seed)
    qpos, qvel = _random_states(rng, n)
    actions = rng.uniform(-1.2, 1.2, (n, 2))
    states = np.concatenate([qpos, qvel[:, :2], np.zeros((n, 2))], -1)
    ours = sim.query(torch.as_tensor(states), torch.as_tensor(actions)).numpy()
    for i in range(n):
        ref, obs = _gym_step(env, qpos[i], qvel[i], np.clip(actions[i], -1, 1))
        np.testing.assert_allclose(ours[i], ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ours[i, 4:6], obs[6:8], atol=1e-9)  # velocities as gym observes them
        if obs_tip_atol is not None:  # gym's observed fingertip comes from the last RK4 stage
            np.testing.assert_allclose(ours[i, 6:8], obs[8:10], atol=obs_tip_atol)
        np.testing.assert_allclose(ours[i, 2:4], obs[4:6], atol=1e-12)


def test_matches_gymnasium_reacher_v5(gym_env):
    _compare(make_simulator("reacher", dtype=torch.float64), gym_env)


@pytest.mark.parametrize(
    "overrides",
    [
        {"stiffness0": 50.0, "stiffness1": 100.0, "springref0": 1.0, "springref1": -0.5},
        {"damping0": 3.0, "armature1": 0.3, "gear0": 120.0},
        {"mass_body0": 0.1, "mass_body1": 0.02, "mass_fingertip": 0.01},
    ],
)
def test_knobs_match_gymnasium_model_with_same_fields(gym_env, overrides):
    model = gym_env.model
    saved = {f: getattr(model, f).copy() for f in ("jnt_stiffness", "qpos_spring", "dof_damping", "dof_armature", "actuator_gear", "body_mass", "body_inertia")}
    try:
        for key, v in overrides.items():
            j = int(key[-1]) if key[-1].isdigit() and not key.startswith("mass") else None
            if key.startswith("stiffness"):
                model.jnt_stiffness[j] = v
            elif key.startswith("springref"):
                model.qpos_spring[j] = v
            elif key.startswith("damping"):
                model.dof_damping[j] = v
            elif key.startswith("armature"):
                model.dof_armature[j] = v
            elif key.startswith("gear"):
                model.actuator_gear[j, 0] = v
            else:
                bid = model.body(key.removeprefix("mass_")).id
                model.body_inertia[bid] = saved["body_inertia"][bid] * v / saved["body_mass"][bid]
                model.body_mass[bid] = v
        # derived constants (invweight, subtree masses) as if the XML had these values
        spring = model.qpos_spring.copy()
        mujoco.mj_setConst(model, gym_env.data)
        model.qpos_spring[:] = spring
        _compare(make_simulator("reacher", dtype=torch.float64, **overrides), gym_env, n=15, seed=1, obs_tip_atol=None)
    finally:
        for f, v in saved.items():
            getattr(model, f)[:] = v
        mujoco.mj_setConst(model, gym_env.data)


def test_stiffness_pulls_towards_spring_reference():
    s = torch.zeros(1, 8, dtype=torch.float64)
    a = torch.zeros(1, 2, dtype=torch.float64)
    free = make_simulator("reacher", dtype=torch.float64).query(s, a)
    assert free[0, 4:6].abs().max() < 1e-12  # no stiffness: at rest stays at rest
    up = make_simulator("reacher", dtype=torch.float64, stiffness0=50.0, springref0=1.0).query(s, a)
    down = make_simulator("reacher", dtype=torch.float64, stiffness0=50.0, springref0=-1.0).query(s, a)
    assert up[0, 4] > 0 and down[0, 4] < 0
    stiffer = make_simulator("reacher", dtype=torch.float64, stiffness0=100.0, springref0=1.0).query(s, a)
    assert stiffer[0, 4] > up[0, 4]


def test_physics_directions():
    s = torch.zeros(1, 8, dtype=torch.float64)
    a = torch.ones(1, 2, dtype=torch.float64)
    nominal = make_simulator("reacher", dtype=torch.float64)
    base = nominal.query(s, a)[0, 4]
    assert nominal.perturbed("armature0", 1.0).query(s, a)[0, 4] < base  # more inertia, slower
    assert nominal.perturbed("gear0", 0.5).query(s, a)[0, 4] > base  # more torque, faster
    assert nominal.perturbed("mass_body1", 4.0).query(s, a)[0, 4] < base
    moving = torch.zeros(1, 8, dtype=torch.float64)
    moving[0, 4] = 10.0
    zero = torch.zeros(1, 2, dtype=torch.float64)
    assert nominal.perturbed("damping0", 2.0).query(moving, zero)[0, 4] < nominal.query(moving, zero)[0, 4]
    halved = nominal.perturbed("dt", -0.5)
    assert halved.params["dt"] == pytest.approx(0.01)
    assert abs(halved.query(s, a)[0, 0]) < abs(nominal.query(s, a)[0, 0])


def test_tip_coordinates_ignored_on_input_and_consistent():
    sim = make_simulator("reacher", dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    s = sim.sample_initial_state(16, generator=g).double()
    a = torch.rand(16, 2, generator=g, dtype=torch.float64) * 2 - 1
    garbage = s.clone()
    garbage[:, 6:] = 0.4
    torch.testing.assert_close(sim.query(s, a), sim.query(garbage, a))
    # the start state's tip-minus-target matches forward kinematics of its qpos
    zero_v = s.clone()
    zero_v[:, 4:6] = 0.0
    rest = sim.with_params(damping0=0.0, damping1=0.0).query(zero_v, torch.zeros(16, 2, dtype=torch.float64))
    torch.testing.assert_close(rest[:, 6:], s[:, 6:], atol=1e-12, rtol=0)


def test_initial_state_distribution():
    sim = make_simulator("reacher")
    s = sim.sample_initial_state(4000, generator=torch.Generator().manual_seed(1))
    assert s[:, :2].abs().max() <= 0.1
    assert s[:, 4:6].abs().max() <= 0.005
    radius = s[:, 2:4].norm(dim=-1)
    assert radius.max() <= 0.2
    # uniform in the disc: P(r < 0.1) = 1/4
    assert abs((radius < 0.1).float().mean().item() - 0.25) < 0.03


def test_model_reused_and_threads_agree():
    sim = make_simulator("reacher", dtype=torch.float64)
    model, datas = sim.model, list(sim._datas)
    g = torch.Generator().manual_seed(2)
    s = sim.sample_initial_state((8, 3), generator=g).double()
    a = torch.rand(8, 3, 2, generator=g, dtype=torch.float64) * 2 - 1
    out = sim.query(s, a)
    # history independence: another query in between (joint limits active) changes nothing
    limit = torch.zeros(4, 8, dtype=torch.float64)
    limit[:, 1] = 2.99
    limit[:, 5] = 30.0
    sim.query(limit, torch.ones(4, 2, dtype=torch.float64))
    torch.testing.assert_close(sim.query(s, a), out)
    assert sim.model is model and all(x is y for x, y in zip(sim._datas, datas))
    threaded = make_simulator("reacher", dtype=torch.float64, num_threads=2)
    torch.testing.assert_close(threaded.query(s, a), out)
    assert threaded.with_params(stiffness0=1.0).num_threads == 2
    with pytest.raises(ValueError, match="num_threads"):
        make_simulator("reacher", num_threads=0)


def test_sample_state_space_is_consistent_and_spread():
    """States over S for planners: angles / target / velocities uniform in the box, and the
    fingertip - target coordinates equal to the forward kinematics of the angles and the target."""
    sim = make_simulator("reacher")
    s = sim.sample_state_space(256, generator=torch.Generator().manual_seed(0))
    assert s.shape == (256, 8) and s.dtype == sim.dtype
    low, high = sim.state_bounds
    assert ((s[:, :6] >= low[:6]) & (s[:, :6] <= high[:6])).all()
    assert float(s[:, 0].min()) < -2.5 and float(s[:, 0].max()) > 2.5  # the whole angle range
    # a query with zero torque from these states keeps the tip - target coordinates consistent
    nxt = sim.query(s, torch.zeros(256, 2, dtype=s.dtype))
    again = sim.sample_state_space(256, generator=torch.Generator().manual_seed(0))
    assert torch.equal(s, again)
    expected = sim._tip_minus_target(s[:, :4].double().numpy())
    np.testing.assert_allclose(s[:, 6:].double().numpy(), expected, atol=1e-5)
    assert torch.isfinite(nxt).all()
    with pytest.raises(ValueError, match="n must be an int >= 1"):
        sim.sample_state_space(0)
