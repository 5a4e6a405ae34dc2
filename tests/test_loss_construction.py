"""FQILoss / RFQILoss built the TorchRL way: from specs, from TensorDict modules, any batch shape,
and a readable ``value_estimator``."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.modules import MLP
from torchrl.objectives.value.advantages import ValueEstimatorBase

from torchrl_dr.modules import ActionVAE, PerturbationActor, TwinCritic
from torchrl_dr.objectives import FQILoss, RFQILoss

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

R_BOUNDS = (-16.3, 0.0)
A_BOUNDS = ([-2.0], [2.0])
O_BOUNDS = ([-3.2, -8.0, -1.0], [3.2, 8.0, 1.0])


def _batch(b: int, k: int | None = None, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    data = {
        "observation": torch.rand(b, 3, generator=g) * 2 - 1,
        "action": torch.rand(b, 1, generator=g) * 4 - 2,
        "rho": 0.1 + 0.5 * torch.rand(b, 1, generator=g),
        ("next", "observation"): torch.rand(b, 3, generator=g) * 2 - 1,
        ("next", "reward"): -torch.rand(b, 1, generator=g) * 16,
        ("next", "done"): torch.zeros(b, 1, dtype=torch.bool),
        ("next", "terminated"): torch.rand(b, 1, generator=g) < 0.1,
        ("next", "truncated"): torch.zeros(b, 1, dtype=torch.bool),
    }
    if k is not None:
        data[("next", "observation_samples")] = torch.rand(b, k, 3, generator=g) * 2 - 1
        data[("next", "reward_samples")] = -torch.rand(b, k, 1, generator=g) * 16
    return TensorDict(data, [b])


def _nets(fd: int = 3) -> dict:
    torch.manual_seed(0)
    return {
        "vae_network": ActionVAE(fd, 1, hidden=(16, 16)),
        "actor_network": PerturbationActor(fd, 1, hidden=(16, 16)),
        "qvalue_network": TwinCritic(fd, 1, hidden=(16, 16)),
    }


CONFIGS = {
    "fqi_single": (FQILoss, dict(), None),
    "fqi_k": (FQILoss, dict(sample_mode="k_samples"), 4),
    "rfqi_tv_single_state_floor": (
        RFQILoss, dict(divergence="tv", rho=0.3, sample_mode="single", tv_floor="state_sample", floor_states=64), None),
    "rfqi_tv_single_per_sample_rho": (
        RFQILoss, dict(divergence="tv", rho=0.3, sample_mode="single", per_sample_rho=True), None),
    "rfqi_kl_k": (RFQILoss, dict(divergence="kl", rho=0.3), 4),
}


def _dims_form(name: str):
    cls, kw, k = CONFIGS[name]
    return cls(3, 1, action_bounds=A_BOUNDS, observation_bounds=O_BOUNDS, reward_bounds=R_BOUNDS, seed=1,
               **_nets(), **kw), k


def _spec_form(name: str):
    cls, kw, k = CONFIGS[name]
    obs_spec = Composite(observation=Bounded(low=torch.tensor(O_BOUNDS[0]), high=torch.tensor(O_BOUNDS[1]), shape=(3,)))
    return cls(action_spec=Bounded(-2.0, 2.0, shape=(1,)), observation_spec=obs_spec, reward_bounds=R_BOUNDS,
               seed=1, **_nets(), **kw), k


def _assert_same_outputs(a: TensorDict, b: TensorDict) -> None:
    assert set(a.keys()) == set(b.keys())
    for key in a.keys():
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize("name", list(CONFIGS))
def test_construction_from_specs_equals_the_dims_form(name: str) -> None:
    dims, k = _dims_form(name)
    specs, _ = _spec_form(name)
    sd_a, sd_b = dims.state_dict(), specs.state_dict()
    assert list(sd_a) == list(sd_b)
    for key in sd_a:
        if isinstance(sd_a[key], torch.Tensor):
            assert torch.equal(sd_a[key], sd_b[key]), key
    td = _batch(32, k)
    for _ in range(2):
        _assert_same_outputs(dims(td.clone()), specs(td.clone()))


def test_spec_errors_and_mixed_forms() -> None:
    nets = _nets()
    # explicit values that agree with the spec are accepted
    loss = FQILoss(3, action_spec=Bounded(-2.0, 2.0, shape=(1,)), action_bounds=A_BOUNDS, **nets)
    assert (loss.observation_dim, loss.action_dim) == (3, 1) and loss.observation_box is None
    # an unbounded observation spec gives the dim and no box
    loss = FQILoss(observation_spec=Unbounded(shape=(3,)), action_bounds=A_BOUNDS, action_dim=1, **_nets())
    assert loss.observation_dim == 3 and loss.observation_box is None
    with pytest.raises(ValueError, match="contradict"):
        FQILoss(3, 1, action_spec=Bounded(-1.0, 1.0, shape=(1,)), action_bounds=A_BOUNDS)
    with pytest.raises(ValueError, match="action_dim=2 contradicts"):
        FQILoss(3, 2, action_spec=Bounded(-1.0, 1.0, shape=(1,)))
    with pytest.raises(ValueError, match="observation_dim=4 contradicts"):
        FQILoss(4, observation_spec=Unbounded(shape=(3,)), action_spec=Bounded(-1.0, 1.0, shape=(1,)))
    with pytest.raises(ValueError, match="must be bounded"):
        FQILoss(3, action_spec=Unbounded(shape=(1,)))
    with pytest.raises(ValueError, match="observation_dim and action_dim"):
        FQILoss(action_bounds=A_BOUNDS)
    with pytest.raises(ValueError, match="without the key"):
        FQILoss(observation_spec=Composite(obs=Unbounded(shape=(3,))), action_spec=Bounded(-1.0, 1.0, shape=(1,)))
    with pytest.raises(ValueError, match="changes along"):
        FQILoss(3, action_spec=Bounded(low=torch.tensor([[-1.0], [-2.0]]), high=torch.tensor([[1.0], [2.0]]), shape=(2, 1)))
    with pytest.raises(ValueError, match="state_sample"):
        RFQILoss(observation_spec=Unbounded(shape=(3,)), action_spec=Bounded(-2.0, 2.0, shape=(1,)),
                 reward_bounds=R_BOUNDS, sample_mode="single", tv_floor="state_sample")
    # a batched env's spec with the same box on every row is fine
    loss = FQILoss(3, action_spec=Bounded(-2.0, 2.0, shape=(5, 1)), **_nets())
    assert torch.equal(loss.action_box.center, torch.zeros(1))


@pytest.mark.parametrize("name", list(CONFIGS))
def test_a_batch_of_any_shape_gives_the_loss_of_the_flattened_batch(name: str) -> None:
    a, k = _dims_form(name)
    b, _ = _dims_form(name)
    flat = _batch(100, k)
    nested = flat.clone().reshape(4, 25)
    assert nested.batch_size == (4, 25)
    _assert_same_outputs(a(flat), b(nested))
    # and one transition without a batch dim
    single = flat[0].clone()
    assert a(single)["loss_qvalue"].shape == ()


def test_value_estimator_is_readable_and_is_the_critic_target() -> None:
    loss, k = _dims_form("rfqi_kl_k")
    twin, _ = _dims_form("rfqi_kl_k")
    keys = list(loss.state_dict())
    est = loss.value_estimator
    assert isinstance(est, ValueEstimatorBase) and est is loss.value_estimator
    assert list(loss.state_dict()) == keys  # reading it adds nothing to the state dict
    assert est.gamma == pytest.approx(0.99)
    loss.make_value_estimator(gamma=0.5)
    assert loss.value_estimator.gamma == 0.5
    twin.make_value_estimator(gamma=0.5)
    td = _batch(20, k)
    out = twin(td.clone())
    # the forward pass draws the VAE noise first; draw it here too, then the targets line up
    torch.randn(20, loss.vae_network.latent_dim, generator=loss.generator)
    target = loss.value_estimator.value_estimate(td.clone().reshape(4, 5))
    assert target.shape == (4, 5, 1)
    assert torch.equal(target.mean(), out["target_value"])
    written = loss.value_estimator(td.clone())
    assert written["value_target"].shape == (20, 1)
    with pytest.raises(AttributeError, match="read-only"):
        loss.value_estimator = est
    clone = copy.deepcopy(loss)
    assert clone.value_estimator.loss is clone


def test_tensordict_module_actor_and_critic() -> None:
    nets = _nets()
    plain = FQILoss(3, 1, action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS, seed=2, **copy.deepcopy(nets))
    td_nets = copy.deepcopy(nets)
    td_nets["actor_network"] = TensorDictModule(td_nets["actor_network"], in_keys=["features", "action"],
                                                out_keys=["perturbed_action"])
    td_nets["qvalue_network"] = TensorDictModule(td_nets["qvalue_network"], in_keys=["features", "action"],
                                                 out_keys=["state_action_value"])
    wrapped = FQILoss(3, 1, action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS, seed=2, **td_nets)
    td = _batch(16)
    _assert_same_outputs(plain(td.clone()), wrapped(td.clone()))
    # the BCQ evaluation policy runs through the wrapped modules too
    obs = TensorDict({"observation": td["observation"]}, [16])
    assert torch.equal(plain.policy(seed=1)(obs.clone())["action"], wrapped.policy(seed=1)(obs.clone())["action"])
    # a TorchRL MLP critic with two heads (MLP concatenates its inputs)
    torch.manual_seed(3)
    critic = TensorDictModule(MLP(in_features=4, out_features=2, num_cells=[16, 16]),
                              in_keys=["features", "action"], out_keys=["state_action_value"])
    loss = FQILoss(3, 1, action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS, qvalue_network=critic,
                   vae_network=ActionVAE(3, 1, hidden=(16, 16)))
    out = loss(td)
    out["loss_qvalue"].backward()
    grads = [p.grad for p in loss.qvalue_network_params.values(True, True)]
    assert grads and all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(float(g.abs().sum()) > 0 for g in grads)
    with pytest.raises(ValueError, match="ActionVAE-like"):
        FQILoss(3, 1, action_bounds=A_BOUNDS, vae_network=critic)


def test_tensordict_module_dual_network() -> None:
    torch.manual_seed(0)
    dual = TensorDictModule(MLP(in_features=4, out_features=1, num_cells=[8]), in_keys=["features", "action"],
                            out_keys=["eta"])
    loss = RFQILoss(3, 1, divergence="tv", rho=0.3, sample_mode="single", action_bounds=A_BOUNDS,
                    reward_bounds=R_BOUNDS, dual_network=dual, **_nets())
    out = loss(_batch(16))
    assert out["loss_dual"].shape == () and torch.isfinite(out["loss_dual"])
