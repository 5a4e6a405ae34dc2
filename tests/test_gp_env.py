"""Tests of GPModelEnv: specs, mean/sample/K-sample steps, seeding, Collector and CEMPlanner."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_dr.collectors import MVRCollector
from torchrl_dr.envs import GPModelEnv, make_simulator
from torchrl_dr.angles import wrap_angle
from torchrl_dr.models import GPDynamicsModel


@pytest.fixture(scope="module")
def trained():
    out = {}
    for name, budget in (("pendulum", 40), ("cartpole", 30)):
        sim = make_simulator(name)
        model = GPDynamicsModel.from_simulator(sim)
        MVRCollector(sim, model, budget, seed=0, num_candidates=512, progress=False).run()
        out[name] = (sim, model)
    return out


@pytest.mark.parametrize("name", ["pendulum", "cartpole"])
@pytest.mark.parametrize("kw", [dict(mode="mean"), dict(mode="sample"), dict(mode="sample", num_samples=4),
                                dict(mode="mean", num_samples=3, include_model_std=True)])
def test_check_env_specs(trained, name, kw):
    sim, model = trained[name]
    env = GPModelEnv(model, sim, seed=0, **kw)
    check_env_specs(env)
    batched = GPModelEnv(model, sim, seed=0, batch_size=[3], **kw)
    check_env_specs(batched)


def test_mean_mode_is_posterior_mean_and_reward_from_simulator(trained):
    sim, model = trained["pendulum"]
    env = GPModelEnv(model, sim, mode="mean", seed=1)
    td = env.reset(TensorDict(batch_size=[8]))
    td["action"] = torch.rand(8, 1) * 6 - 3  # partly outside the box: clipped like the simulator
    out = env.step(td)
    clipped = td["action"].clamp(-2, 2)
    expected, _ = model.predict(td["observation"], clipped, return_std=False)
    assert torch.allclose(out["next", "observation"], expected)
    r = sim.reward(td["observation"], td["action"], out["next", "observation"])
    assert torch.allclose(out["next", "reward"][:, 0], r)
    assert (out["next", "step_count"] == 1).all()


def test_sample_mode_seeded_and_has_nominal_noise(trained):
    sim, model = trained["pendulum"]
    state = torch.tensor([[0.3, 1.0]]).expand(4000, 2)
    action = torch.full((4000, 1), 0.5)
    td = TensorDict({"observation": state, "action": action}, [4000])

    def draw(seed):
        return GPModelEnv(model, sim, mode="sample", seed=seed).step(td.clone())["next", "observation"]

    a, b, c = draw(0), draw(0), draw(1)
    assert torch.equal(a, b) and not torch.equal(a, c)
    mean, _ = model.predict(state[:1], action[:1], return_std=False)
    half = (model.state_high - model.state_low).float() / 2
    dev = a - mean
    dev[:, 0] = wrap_angle(dev[:, 0])
    assert torch.allclose(dev.mean(0), torch.zeros(2), atol=4 * 0.01 * half.max() / 4000**0.5 * 3)
    assert torch.allclose(dev.std(0), 0.01 * half, rtol=0.08)


def test_k_samples_shapes_and_statistics(trained):
    sim, model = trained["cartpole"]
    env = GPModelEnv(model, sim, mode="mean", num_samples=500, noise_std=0.02, seed=3)
    td = env.reset(TensorDict(batch_size=[2]))
    td["action"] = torch.zeros(2, 1)
    out = env.step(td)
    samples = out["next", "observation_samples"]
    assert samples.shape == (2, 500, 4) and out["next", "reward_samples"].shape == (2, 500, 1)
    half = (model.state_high - model.state_low).float() / 2
    dev = samples - out["next", "observation"].unsqueeze(1)
    dev[..., 2] = wrap_angle(dev[..., 2])
    assert torch.allclose(dev.std(1), (0.02 * half).expand(2, 4), rtol=0.15)
    r = sim.reward(td["observation"].unsqueeze(1).expand(2, 500, 4), torch.zeros(2, 500, 1), samples)
    assert torch.allclose(out["next", "reward_samples"][..., 0], r)


def test_horizon_truncates_and_batched_rollout(trained):
    sim, model = trained["cartpole"]
    env = GPModelEnv(model, sim, seed=0)
    td = env.rollout(sim.horizon + 3, break_when_any_done=False, tensordict=env.reset(TensorDict(batch_size=[5])),
                     auto_reset=False)
    assert td.shape == (5, sim.horizon + 3)
    trunc = td["next", "truncated"][0, :, 0]
    assert not trunc[: sim.horizon - 1].any() and trunc[sim.horizon - 1]
    # TorchRL resets truncated sub-envs when not breaking: counting restarts from the initial state
    assert td["next", "step_count"][0, sim.horizon, 0] == 1 and not trunc[sim.horizon:].any()
    assert not td["next", "terminated"].any()
    stopped = env.rollout(100, tensordict=env.reset(TensorDict(batch_size=[5])), auto_reset=False)
    assert stopped.shape == (5, sim.horizon)


def test_initial_states_from_simulator_and_set_state(trained):
    sim, model = trained["pendulum"]
    env = GPModelEnv(model, sim, seed=7)
    s = env.reset(TensorDict(batch_size=[2000]))["observation"]
    ref = sim.sample_initial_state(2000, generator=torch.Generator().manual_seed(7))
    assert torch.equal(s, ref)
    given = torch.tensor([[0.1, 0.2]])
    td = env.reset(TensorDict({"observation": given}, [1]), set_state=True)
    assert torch.equal(td["observation"], given)


def test_works_with_torchrl_collector(trained):
    from torchrl.collectors import Collector
    from torchrl.envs.utils import RandomPolicy

    sim, model = trained["pendulum"]
    env = GPModelEnv(model, sim, mode="sample", seed=0)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=30, total_frames=60,
                          auto_register_policy_transforms=False)
    sizes = [b.numel() for b in collector]
    collector.shutdown()
    assert sizes == [30, 30]


def test_cem_planner_plans_on_the_model(trained):
    from torchrl.modules import CEMPlanner

    sim, model = trained["pendulum"]
    env = GPModelEnv(model, sim, mode="mean", seed=0)
    torch.manual_seed(0)
    planner = CEMPlanner(env, planning_horizon=6, optim_steps=3, num_candidates=32, top_k=6)
    td = TensorDict({"observation": torch.tensor([[2.5, 0.0], [-2.5, 0.0]]),
                     "step_count": torch.zeros(2, 1, dtype=torch.int64)}, [2])
    out = planner(td)
    act = out["action"]
    assert act.shape == (2, 1) and (act.abs() <= 2.0).all()
    single = planner(env.reset())
    assert single["action"].shape == (1,)


def test_bad_arguments_raise(trained):
    sim, model = trained["pendulum"]
    with pytest.raises(ValueError, match="mode"):
        GPModelEnv(model, sim, mode="median")
    with pytest.raises(ValueError, match="num_samples"):
        GPModelEnv(model, sim, num_samples=-1)
    with pytest.raises(ValueError, match="dims"):
        GPModelEnv(model, make_simulator("cartpole"))
    env = GPModelEnv(model, sim, seed=0)
    td = TensorDict({"observation": torch.tensor([[float("nan"), 0.0]]), "action": torch.zeros(1, 1)}, [1])
    with pytest.raises(ValueError, match="NaN"):
        env.step(td)


def test_nan_action_and_bad_reset_raise(trained):
    sim, model = trained["pendulum"]
    env = GPModelEnv(model, sim, seed=0)
    td = TensorDict({"observation": torch.zeros(1, 2), "action": torch.tensor([[float("nan")]])}, [1])
    with pytest.raises(ValueError, match="action"):
        env.step(td)
    with pytest.raises(ValueError, match="NaN"):
        model.predict(torch.tensor([[float("inf"), 0.0]]), torch.zeros(1, 1))
    with pytest.raises(ValueError, match="trailing dimension 2"):
        env.reset(TensorDict({"observation": torch.zeros(3, 5)}, [3]), set_state=True)


def test_project_to_state_box_keeps_states_in_S_and_rewards_in_bounds():
    sim = make_simulator("pendulum")
    model = GPDynamicsModel.from_simulator(sim, hyperparams="pendulum")
    MVRCollector(sim, model, 20, num_candidates=200, seed=0, progress=False).run()
    env = GPModelEnv(model, sim, seed=0, num_samples=3, project_to_state_box=True)
    check_env_specs(env, tensordict=env.reset(TensorDict({}, [4])))
    env.num_projected = env.num_predicted = 0
    raw = GPModelEnv(model, sim, seed=0)
    low, high = sim.state_bounds
    r_min, r_max = sim.reward_bounds
    gen = torch.Generator().manual_seed(0)
    td = env.reset(TensorDict({}, [256]))
    outside = 0
    for _ in range(40):
        td["action"] = 4 * torch.rand(256, 1, generator=gen) - 2
        step = env.step(td.clone())["next"]
        nxt = step["observation"]
        assert ((nxt >= low) & (nxt <= high)).all()
        samples = step["observation_samples"]
        assert ((samples >= low) & (samples <= high)).all()
        assert ((step["reward"] >= r_min) & (step["reward"] <= r_max)).all()
        torch.testing.assert_close(step["reward"][:, 0], sim.reward(td["observation"], td["action"], nxt))
        # the projection only moves predictions that left S, coordinate-wise onto the box
        raw_next = raw.step(td.clone())["next", "observation"]
        torch.testing.assert_close(nxt, torch.maximum(torch.minimum(raw_next, high), low))
        outside += int(((raw_next < low) | (raw_next > high)).any(-1).sum())
        td = env.step_mdp(env.step(td))
    # the 20-point GP does leave S, and every moved prediction (states and samples) is counted
    assert outside > 0 and env.num_projected >= outside and env.projected_fraction > 0
    assert env.num_predicted == 2 * 40 * 256 * 4  # two steps a loop, 1 state + 3 samples each
    assert raw.projected_fraction is None and raw.num_projected == 0
    assert sim.num_queries == 20


def test_model_std_scale_sets_the_epistemic_spread(trained):
    """K samples of N(mu_n, sigma^2 + beta^2 sigma_n^2): same draws, deviations scaled exactly."""
    sim, model = trained["pendulum"]
    g = torch.Generator().manual_seed(3)
    state = sim.sample_initial_state(5, generator=g)
    action = torch.rand(5, 1, generator=g) * 4 - 2
    x = model.normalize_input(state, action)
    mean, var = model.posterior(x, return_var=True)
    sigma2 = model.noise_std.to(torch.float64) ** 2

    def deviations(**kw):
        env = GPModelEnv(model, sim, mode="mean", num_samples=6, seed=0, **kw)
        td = env.reset(TensorDict({"observation": state}, batch_size=[5]), set_state=True)
        td["action"] = action
        samples = env.step(td)["next", "observation_samples"].to(torch.float64)  # [5, 6, ds]
        return samples - samples.mean(-2, keepdim=True)

    base = deviations(include_model_std=True)
    assert torch.equal(deviations(include_model_std=True, model_std_scale=1.0), base)  # the default
    # beta = 0: the noise alone, as include_model_std=False
    assert torch.allclose(deviations(include_model_std=True, model_std_scale=0.0), deviations(), atol=1e-12)
    beta = 3.0
    ratio = ((sigma2 + beta**2 * var) / (sigma2 + var)).sqrt()  # per state and dim, in delta units
    scaled = deviations(include_model_std=True, model_std_scale=beta)
    # angles are wrapped after sampling; compare the angular velocity (dim 1), never wrapped
    expected = base[..., 1] * ratio[:, None, 1]  # the delta's de-normalisation is affine: ratios carry over
    assert not torch.allclose(scaled[..., 1], base[..., 1], rtol=1e-3)
    assert torch.allclose(scaled[..., 1], expected, rtol=1e-4, atol=1e-5)  # samples are stored in float32
    with pytest.raises(ValueError, match="model_std_scale must be finite and >= 0"):
        GPModelEnv(model, sim, include_model_std=True, model_std_scale=-1.0)
    with pytest.raises(ValueError, match="only enters with include_model_std=True"):
        GPModelEnv(model, sim, model_std_scale=2.0)


@pytest.mark.parametrize("project", [False, True])
def test_mean_transition_is_the_mean_step_as_a_function(trained, project):
    sim, model = trained["cartpole"]
    env = GPModelEnv(model, sim, mode="mean", seed=2, batch_size=[16], project_to_state_box=project)
    td = env.reset()
    td["action"] = torch.rand(16, 1, generator=torch.Generator().manual_seed(0)) * 4 - 2  # partly outside the box
    out = env.step(td.clone())
    nxt, reward = env.mean_transition(td["observation"], td["action"])
    assert torch.equal(nxt, out["next", "observation"]) and torch.equal(reward, out["next", "reward"][:, 0])
    # any batch shape, no step counts
    nxt2, reward2 = env.mean_transition(td["observation"].view(4, 4, -1), td["action"].view(4, 4, -1))
    assert torch.equal(nxt2.view(16, -1), nxt) and torch.equal(reward2.view(16), reward)
    with pytest.raises(ValueError, match="action"):
        env.mean_transition(td["observation"], td["action"].expand(16, 3))
