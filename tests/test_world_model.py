"""The GP as a TorchRL world model: TensorDictModuleBase, device moves, WorldModel composition, and
GPModelEnv driven by any TensorDict world model."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import check_env_specs
from torchrl.modules import WorldModel

from torchrl_dr.envs import GPModelEnv, make_simulator
from torchrl_dr.models import GPDynamicsModel, KnownReward, gp_world_model


def _fitted(name: str = "pendulum", n: int = 40, seed: int = 0):
    sim = make_simulator(name)
    g = torch.Generator().manual_seed(seed)
    (s_low, s_high), (a_low, a_high) = sim.state_bounds, sim.action_bounds
    s = s_low + (s_high - s_low) * torch.rand(n, sim.state_dim, generator=g)
    a = a_low + (a_high - a_low) * torch.rand(n, sim.action_dim, generator=g)
    model = GPDynamicsModel.from_simulator(sim)
    model.add_transitions(s, a, sim.query(s, a))
    return sim, model


def test_gp_is_a_tensordict_module_with_the_contract_keys():
    sim, model = _fitted()
    assert isinstance(model, TensorDictModuleBase)
    assert model.in_keys == ["observation", "action"]
    assert model.out_keys == [("next", "observation"), ("next", "observation_std")]
    td = TensorDict({"observation": torch.zeros(5, 2), "action": torch.ones(5, 1)}, [5])
    out = model(td)
    mean, std = model.predict(torch.zeros(5, 2), torch.ones(5, 1))
    assert torch.equal(out["next", "observation"], mean) and torch.equal(out["next", "observation_std"], std)


def test_data_and_cholesky_are_buffers_and_the_state_dict_is_unchanged():
    _, model = _fitted()
    names = dict(model.named_buffers())
    for key in ("_x", "_y", "_L", "_jitter", "lengthscales", "state_low"):
        assert key in names
    # the data travels through the extra state (trimmed), not as buffers with spare capacity
    sd = model.state_dict()
    assert not {"_x", "_y", "_L", "_jitter"} & set(sd)
    assert sd["_extra_state"]["L"].shape == (2, 40, 40)
    # Module._apply (what .to(device) runs) reaches the data and the factor: a copying apply gives
    # new storage and the same posterior
    s, a = torch.zeros(3, 2), torch.ones(3, 1)
    before, ptr = model.predict(s, a)[0], model._L.data_ptr()
    model._apply(lambda t: t.clone())
    assert model._L.data_ptr() != ptr
    assert torch.equal(model.predict(s, a)[0], before)
    with pytest.raises(TypeError, match="float64"):
        model.float()


def test_gp_composes_as_the_dynamics_of_torchrl_world_model():
    sim, model = _fitted()
    wm = gp_world_model(model, sim)
    assert isinstance(wm, WorldModel) and wm.dynamics is model and isinstance(wm.reward_head, KnownReward)
    s = torch.tensor([[0.3, -1.0], [2.0, 4.0]])
    a = torch.tensor([[1.0], [-0.5]])
    out = wm(TensorDict({"observation": s, "action": a}, [2]))
    mean, _ = model.predict(s, a)
    assert torch.equal(out["observation"], s)  # identity encoder
    assert torch.equal(out["next", "observation"], mean)
    assert torch.allclose(out["next", "reward"], sim.reward(s, a, mean).unsqueeze(-1))
    assert sim.num_queries == 40  # the reward head never queries the simulator


@pytest.mark.parametrize("project", [False, True])
def test_env_on_the_world_model_equals_env_on_the_gp(project):
    sim, model = _fitted()
    a = torch.rand(4, 12, 1, generator=torch.Generator().manual_seed(3)) * 6 - 3  # partly clipped
    rollouts = []
    for wm in (model, gp_world_model(model, sim)):
        env = GPModelEnv(wm, sim, mode="mean", seed=5, project_to_state_box=project)
        td = env.reset(TensorDict(batch_size=[4]))
        obs, rew = [], []
        for t in range(12):
            td["action"] = a[:, t]
            td = env.step(td)
            obs.append(td["next", "observation"])
            rew.append(td["next", "reward"])
            td = td["next"].exclude("reward")
        rollouts.append((torch.stack(obs), torch.stack(rew), env.num_projected))
    (o1, r1, p1), (o2, r2, p2) = rollouts
    assert torch.allclose(o1, o2, atol=1e-6) and torch.allclose(r1, r2, atol=1e-5) and p1 == p2


def test_env_accepts_any_tensordict_world_model():
    sim = make_simulator("pendulum")
    calls = []

    class Damped(nn.Module):
        def forward(self, s, a):
            calls.append(s.shape)
            return 0.5 * s

    wm = TensorDictModule(Damped(), in_keys=["observation", "action"], out_keys=[("next", "observation")])
    env = GPModelEnv(wm, sim, seed=0)
    check_env_specs(env)
    td = env.reset(TensorDict(batch_size=[3]))
    td["action"] = torch.zeros(3, 1)
    out = env.step(td)
    assert calls  # _step called world_model(td)
    assert torch.allclose(out["next", "observation"], 0.5 * td["observation"])
    s = td["observation"]
    assert torch.allclose(out["next", "reward"], sim.reward(s, td["action"], 0.5 * s).unsqueeze(-1))
    with pytest.raises(ValueError, match="deterministic model"):
        GPModelEnv(wm, sim, mode="sample")
    with pytest.raises(ValueError, match="writing \\('next', 'observation'\\)"):
        GPModelEnv(nn.Linear(3, 2), sim)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_gp_moves_to_cuda_with_its_data_and_cholesky_factor():
    sim, model = _fitted(n=60)
    s = torch.randn(16, 2, dtype=torch.float64)
    a = torch.rand(16, 1, dtype=torch.float64) * 4 - 2
    mean_cpu, std_cpu = model.predict(s, a)
    model = model.to("cuda")
    for name, buf in model.named_buffers():
        assert buf.device.type == "cuda", name
    assert model.cholesky.device.type == "cuda"
    mean, std = model.predict(s.cuda(), a.cuda())
    assert mean.device.type == "cuda"
    assert torch.allclose(mean.cpu(), mean_cpu, atol=1e-8) and torch.allclose(std.cpu(), std_cpu, atol=1e-8)
    # incremental updates and the TensorDict face stay on the device
    model.add_transitions(s.cuda(), a.cuda(), s.cuda() + 0.01)
    out = model(TensorDict({"observation": s.cuda(), "action": a.cuda()}, [16], device="cuda"))
    assert out["next", "observation"].device.type == "cuda" and model.num_train == 76
    # a CUDA state dict loads into a CPU model with identical predictions
    cpu = GPDynamicsModel.from_simulator(sim)
    cpu.load_state_dict(model.state_dict())
    assert torch.allclose(cpu.predict(s, a)[0], model.predict(s.cuda(), a.cuda())[0].cpu(), atol=1e-8)
