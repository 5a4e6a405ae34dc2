"""The repairs of the offline chain: TV target and floor, angle features, target schedule, K-sample control."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import HardUpdate

from torchrl_dr.modules import ActionVAE, PerturbationActor, TwinCritic
from torchrl_dr.objectives import FQILoss, RFQILoss
from torchrl_dr.objectives.rfqi import tv_sample_target
from torchrl_dr.trainers import OfflineTrainer
from torchrl_dr.trainers.offline import memmap_replay_buffer

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

S_BOUNDS = ([-math.pi, -8.0], [math.pi, 8.0])  # Pendulum's state box (theta, theta_dot)
A_BOUNDS = ([-2.0], [2.0])
R_BOUNDS = (0.0, 1.0)


def _nets(feature_dim: int) -> dict:
    return {
        "vae_network": ActionVAE(feature_dim, 1, hidden=(32, 32)),
        "actor_network": PerturbationActor(feature_dim, 1, hidden=(32, 32)),
        "qvalue_network": TwinCritic(feature_dim, 1, hidden=(32, 32)),
    }


def _batch(b: int, seed: int = 0, k: int | None = None) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    low, high = torch.tensor(S_BOUNDS[0]), torch.tensor(S_BOUNDS[1])
    data = {
        "observation": low + (high - low) * torch.rand(b, 2, generator=g),
        "action": torch.rand(b, 1, generator=g) * 4 - 2,
        ("next", "observation"): low + (high - low) * torch.rand(b, 2, generator=g),
        ("next", "reward"): torch.rand(b, 1, generator=g),
        ("next", "done"): torch.zeros(b, 1, dtype=torch.bool),
        ("next", "terminated"): torch.zeros(b, 1, dtype=torch.bool),
    }
    if k is not None:
        data[("next", "observation_samples")] = low + (high - low) * torch.rand(b, k, 2, generator=g)
        data[("next", "reward_samples")] = torch.rand(b, k, 1, generator=g)
    return TensorDict(data, [b])


class _ConstantEta(nn.Module):
    """An adversarial dual network: eta(s, a) = a constant far above every backup."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = nn.Parameter(torch.tensor(float(value)))

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.value.expand(obs.shape[:-1])


def _rfqi(tv_target: str, tv_floor: str = "batch", gamma: float = 0.001, **kw) -> RFQILoss:
    torch.manual_seed(0)
    return RFQILoss(2, 1, divergence="tv", rho=0.5, sample_mode="single", action_bounds=A_BOUNDS,
                    observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS, gamma=gamma, tv_target=tv_target,
                    tv_floor=tv_floor, seed=0, **_nets(2), **kw)


# ------------------------------------------------------------------------------------ 1. TV target
@pytest.mark.parametrize("tv_floor", ["batch", "zero", "state_sample"])
def test_tv_target_is_never_below_the_floor_for_an_adversarial_eta(tv_floor: str) -> None:
    # rewards in [0, 1], gamma ~ 0, eta = 1000 far above every backup (the failure case: the
    # released target is about -499.5 there, every valid robust value is >= m >= 0).
    td = _batch(64)
    for tv_target in ("dual_clamped", "closed_form"):
        extra = {} if tv_target == "closed_form" else {"dual_network": _ConstantEta(1000.0)}
        loss = _rfqi(tv_target, tv_floor, **extra)
        obs, action = loss._obs(td["observation"]), loss.action_box.normalize(td["action"])
        with torch.no_grad():
            target, aux = loss._target(td, obs, action)
        floor = aux["floor"]
        assert (aux["y"] >= floor - 1e-6).all() or tv_floor == "state_sample"
        assert (target >= torch.minimum(aux["y"], floor) - 1e-6).all(), tv_target
        out = loss(td)
        assert out["target_value"] >= out["tv_floor_value"] - 1e-6
    released = _rfqi("dual", tv_floor, dual_network=_ConstantEta(1000.0))
    with torch.no_grad():
        target, aux = released._target(td, released._obs(td["observation"]), released.action_box.normalize(td["action"]))
    assert target.max() < -400  # the defect the clamp repairs


def test_closed_form_equals_the_dual_at_its_maximiser() -> None:
    g = torch.Generator().manual_seed(1)
    y = torch.rand(50, generator=g, dtype=torch.float64) * 10
    floor = torch.tensor(2.0, dtype=torch.float64)  # some y lie below the floor (min(y, m) branch)
    rho = 0.3
    closed = tv_sample_target(y, floor, rho, "closed_form")
    torch.testing.assert_close(closed, (1 - rho) * y + rho * torch.minimum(y, floor))
    # the dual at eta* = y, and the maximum of the dual over a fine eta grid, are the closed form
    torch.testing.assert_close(tv_sample_target(y, floor, rho, "dual", eta=y), closed)
    grid = torch.linspace(-5, 15, 20001, dtype=torch.float64)
    duals = tv_sample_target(y[:, None].expand(-1, grid.numel()), floor, rho, "dual", eta=grid.expand(50, -1))
    torch.testing.assert_close(duals.max(-1).values, closed, atol=1e-3, rtol=0)
    assert (duals <= closed[:, None] + 1e-12).all()  # the dual is a lower bound at every eta
    # the clamped dual lies between min(y, m) and the closed form for every eta
    clamped = tv_sample_target(y[:, None].expand(-1, grid.numel()), floor, rho, "dual_clamped", eta=grid.expand(50, -1))
    assert (clamped >= torch.minimum(y, floor)[:, None] - 1e-12).all()
    assert (clamped <= closed[:, None] + 1e-12).all()
    with pytest.raises(ValueError, match="tv_target"):
        tv_sample_target(y, floor, rho, "exact")
    with pytest.raises(ValueError, match="eta"):
        tv_sample_target(y, floor, rho, "dual_clamped")


def test_closed_form_has_no_dual_network_and_bad_settings_raise() -> None:
    loss = _rfqi("closed_form")
    assert loss.dual_network is None
    assert "loss_dual" not in loss(_batch(8)).keys()
    with pytest.raises(ValueError, match="dual_network"):
        _rfqi("closed_form", dual_network=_ConstantEta(1.0))
    with pytest.raises(ValueError, match="tv_target"):
        _rfqi("exact")
    with pytest.raises(ValueError, match="tv_floor"):
        _rfqi("dual", "median")
    with pytest.raises(ValueError, match="floor_quantile"):
        _rfqi("dual", "state_sample", floor_quantile=1.0)
    with pytest.raises(ValueError, match="observation_bounds"):
        RFQILoss(2, 1, sample_mode="single", action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS, tv_floor="state_sample")


# ------------------------------------------------------------------------------------ 2. floor over S
def test_state_sample_floor_does_not_depend_on_the_batch_size() -> None:
    loss = _rfqi("closed_form", "state_sample", gamma=0.9, floor_states=256, floor_quantile=0.05, floor_clip=False)
    floors = {b: float(copy.deepcopy(loss)(_batch(b, seed=b))["tv_floor_value"]) for b in (100, 500)}
    assert floors[100] == floors[500]
    # it is gamma times the quantile of V over the fixed state sample, with the target networks
    v = loss._next_state_value(loss._floor_features, loss.num_target_actions, loss._floor_latents)
    assert floors[100] == pytest.approx(0.9 * torch.quantile(v.double(), 0.05).item(), rel=1e-6)
    # the released minibatch estimate does change with the batch size (so this test can fail)
    batch = _rfqi("closed_form", "batch", gamma=0.9)
    assert float(batch(_batch(100, seed=100))["tv_floor_value"]) != float(batch(_batch(500, seed=500))["tv_floor_value"])


@pytest.mark.parametrize("shift,want", [(-50.0, 0.0), (3.0, None), (1e4, 1 / (1 - 0.9))])
def test_state_sample_floor_is_projected_onto_the_value_range(shift: float, want: float | None) -> None:
    """V below 0 or above 1/(1 - gamma) off the data cannot drag m out of [0, gamma/(1 - gamma)]."""
    clipped = _rfqi("closed_form", "state_sample", gamma=0.9, floor_states=64)
    raw = _rfqi("closed_form", "state_sample", gamma=0.9, floor_states=64, floor_clip=False)
    assert clipped.floor_clip and not raw.floor_clip
    for loss in (clipped, raw):
        real = loss._next_state_value
        loss._next_state_value = lambda *a, real=real: real(*a) * 0.0 + shift  # a V that sits at `shift` over S
    m_raw = float(raw(_batch(16))["tv_floor_value"])
    out = clipped(_batch(16))
    assert m_raw == pytest.approx(0.9 * shift, rel=1e-6)
    assert float(out["tv_floor_value"]) == pytest.approx(0.9 * shift if want is None else 0.9 * want, rel=1e-6)
    if shift < 0:  # every target is then at least (1 - rho) y (the clipped floor is 0)
        assert float(out["target_value"]) > float(raw(_batch(16))["target_value"])


def test_state_sample_floor_is_refreshed_every_k_updates_and_resumes() -> None:
    loss = _rfqi("closed_form", "state_sample", gamma=0.9, floor_states=64, floor_every=3)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    updater = HardUpdate(loss, value_network_update_interval=1)  # target = online: V moves every update
    floors = []
    for i in range(7):
        out = loss(_batch(32, seed=i))
        floors.append(float(out["tv_floor_value"]))
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
        updater.step()
    assert floors[0] == floors[1] == floors[2] and floors[3] == floors[4] == floors[5]
    assert floors[2] != floors[3] and floors[5] != floors[6]
    clone = _rfqi("closed_form", "state_sample", gamma=0.9, floor_states=64, floor_every=3)
    clone.load_state_dict(loss.state_dict())
    assert float(clone(_batch(8))["tv_floor_value"]) == float(copy.deepcopy(loss)(_batch(8))["tv_floor_value"])


# ------------------------------------------------------------------------------------ 3. angle features
def test_angle_features_make_q_continuous_across_pi() -> None:
    eps = 1e-4
    s = torch.tensor([[math.pi - eps, 1.0], [-math.pi + eps, 1.0]])
    a = torch.zeros(2, 1)
    gaps = {}
    for dims in ((0,), ()):
        torch.manual_seed(0)
        fd = 2 + len(dims)
        loss = FQILoss(2, 1, action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, angle_dims=dims, **_nets(fd))
        assert loss.feature_dim == fd
        q = loss.qvalue_network(loss._obs(s), a)
        gaps[dims] = (q[0] - q[1]).abs().max().item()
        out = loss.policy(num_samples=5)(TensorDict({"observation": s}, [2]))  # the policy sees the same features
        assert out["action"].shape == (2, 1)
    assert gaps[(0,)] < 1e-3
    assert gaps[()] > 10 * gaps[(0,)]  # raw angles leave a seam (so this test can fail)
    with pytest.raises(ValueError, match="angle_dims"):
        FQILoss(2, 1, action_bounds=A_BOUNDS, angle_dims=(2,))


def test_dual_network_sees_angle_features() -> None:
    torch.manual_seed(0)
    loss = RFQILoss(2, 1, divergence="tv", rho=0.3, sample_mode="single", action_bounds=A_BOUNDS,
                    observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS, angle_dims=(0,), tv_target="dual_clamped",
                    **_nets(3))
    assert loss.dual_network.net[0].in_features == 3 + 1
    out = loss(_batch(16))
    assert torch.isfinite(out["loss_dual"])


# ------------------------------------------------------------------------------------ 4. target schedule
def _trainer(update: str, **kw) -> OfflineTrainer:
    torch.manual_seed(0)
    loss = FQILoss(2, 1, action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS, **_nets(2))
    rb = memmap_replay_buffer(kw.pop("tmp"), max_size=256, data=_batch(256))
    return OfflineTrainer(loss, rb, total_updates=7, batch_size=16, target_update=update, progress_bar=False, **kw)


def _target_equals_online(trainer: OfflineTrainer) -> bool:
    loss = trainer.loss_module
    return all(torch.equal(p, t) for p, t in zip(loss.qvalue_network_params.values(True, True),
                                                  loss.target_qvalue_network_params.values(True, True)))


def test_hard_target_update_copies_every_m_updates(tmp_path) -> None:
    trainer = _trainer("hard", target_update_period=3, tmp=tmp_path)
    copied = []
    for _ in range(7):
        trainer.step()
        copied.append(_target_equals_online(trainer))
    assert copied == [False, False, True, False, False, True, False]
    soft = _trainer("soft", tau=0.5, tmp=tmp_path / "soft")
    soft.step()
    assert not _target_equals_online(soft)
    with pytest.raises(ValueError, match="target_update"):
        _trainer("polyak", tmp=tmp_path / "bad")
    with pytest.raises(ValueError, match="target_update_period"):
        _trainer("hard", target_update_period=0, tmp=tmp_path / "bad2")


# ------------------------------------------------------------------------------------ 5. K-sample control
def _fqi(mode: str) -> FQILoss:
    torch.manual_seed(0)
    return FQILoss(2, 1, action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS,
                   sample_mode=mode, angle_dims=(0,), seed=3, **_nets(3))


def test_k_sample_fqi_control_with_one_sample_equals_fqi() -> None:
    td = _batch(32)
    td_k = td.clone()
    td_k["next", "observation_samples"] = td["next", "observation"].unsqueeze(1)
    td_k["next", "reward_samples"] = td["next", "reward"].unsqueeze(1)
    outs = []
    for mode, data in (("single", td), ("k_samples", td_k)):
        loss = _fqi(mode)
        opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
        for _ in range(3):
            out = loss(data)
            opt.zero_grad()
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            opt.step()
        outs.append((out, loss.state_dict()))
    for key in ("loss_qvalue", "target_value", "loss_actor"):
        torch.testing.assert_close(outs[0][0][key], outs[1][0][key], rtol=0, atol=0)
    for key, value in outs[0][1].items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(value, outs[1][1][key], rtol=0, atol=0)
    # with K = 2 the control averages the atoms: it differs from FQI on the first next state
    other = _batch(32, 9)
    td_k["next", "observation_samples"] = torch.stack([td["next", "observation"], other["next", "observation"]], 1)
    td_k["next", "reward_samples"] = torch.stack([td["next", "reward"], other["next", "reward"]], 1)
    assert not torch.allclose(_fqi("k_samples")(td_k)["target_value"], _fqi("single")(td)["target_value"])


# ------------------------------------------------------------------------------------ config and pipeline
def _compose(overrides: list[str]):
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from torchrl_dr.config import register_configs

    register_configs()
    conf = str(Path(__file__).resolve().parent.parent / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=False)


@pytest.mark.parametrize(
    "override, message",
    [
        ("algo.mvr_rfqi.tv_target=exact", "algo.mvr_rfqi.tv_target"),
        ("algo.rfqi.tv_floor=median", "algo.rfqi.tv_floor"),
        ("algo.rfqi.tv_floor_quantile=1.0", "tv_floor_quantile"),
        ("algo.rfqi.tv_floor_states=0", "tv_floor_states"),
        ("algo.mvr_fqi.num_target_actions_per_sample=0", "num_target_actions_per_sample"),
        ("algo.target_update=polyak", "algo.target_update"),
        ("algo.target_update_period=0", "target_update_period"),
        ("env.noise_std=0.05", "closed_form"),
        ("behavior.dataset.model_mode=sample", "closed_form"),
    ],
)
def test_validate_rejects_bad_offline_target_settings(override: str, message: str) -> None:
    from torchrl_dr.config import validate

    cfg = _compose(["experiment=pendulum", override])
    with pytest.raises(ValueError, match=message):
        validate(cfg)
    # the stochastic-data check names the remedy, which validates
    if message == "closed_form":
        validate(_compose(["experiment=pendulum", override, "algo.rfqi.tv_target=dual_clamped",
                           "algo.mvr_rfqi.tv_target=dual_clamped"]))


def test_appendix_target_preset_composes() -> None:
    from torchrl_dr.config import validate

    default = _compose(["experiment=pendulum"]).algo
    assert (default.target_update, default.tau) == ("soft", 0.005)  # chosen on 3 seeds (the offline-chain study)
    cfg = _compose(["experiment=pendulum", "+target=appendix"])
    validate(cfg)
    assert (cfg.algo.target_update, cfg.algo.tau) == ("soft", 0.005)
    cfg = _compose(["experiment=pendulum", "+target=hard200"])
    validate(cfg)
    assert (cfg.algo.target_update, cfg.algo.target_update_period) == ("hard", 200)


def test_build_loss_passes_the_new_settings_and_rebuilds_old_artefacts() -> None:
    from omegaconf import OmegaConf

    from torchrl_dr.config import MethodConfig
    from torchrl_dr.pipeline.stages.offline import build_loss

    env = {"name": "pendulum"}
    algo = {"gamma": 0.99, "angle_features": True}
    rfqi = OmegaConf.to_container(OmegaConf.structured(MethodConfig(robust=True, rho=0.2, tv_floor_states=16)))
    loss = build_loss(rfqi, algo, env, seed=0)
    assert (loss.tv_target, loss.tv_floor, loss.angle_dims, loss.feature_dim) == ("closed_form", "state_sample", (0,), 3)
    assert loss.floor_clip and not build_loss(dict(rfqi, tv_floor_clip=False), algo, env, seed=0).floor_clip
    control = dict(rfqi, robust=False, k_samples=4, num_target_actions_per_sample=7)
    fqi = build_loss(control, algo, env, seed=0)
    assert type(fqi) is FQILoss and fqi.sample_mode == "k_samples" and fqi.num_target_actions_per_sample == 7
    # a method spec written before these keys existed: released target, batch floor, raw angles
    old = {k: rfqi[k] for k in ("enabled", "data", "robust", "steps", "batch_size", "rho", "divergence", "k_samples", "epsilon")}
    legacy = build_loss(old, {"gamma": 0.99}, env, seed=0)
    assert (legacy.tv_target, legacy.tv_floor, legacy.angle_dims) == ("dual", "batch", ())
    assert not build_loss({k: v for k, v in rfqi.items() if k != "tv_floor_clip"}, algo, env, seed=0).floor_clip


def test_floor_clip_enters_the_key_only_where_it_changes_the_maths() -> None:
    from omegaconf import OmegaConf

    from torchrl_dr.config import MethodConfig, offline_method_key

    rfqi = OmegaConf.to_container(OmegaConf.structured(MethodConfig(robust=True)))
    assert rfqi["tv_floor_clip"] is True and offline_method_key(rfqi)["tv_floor_clip"] is True
    old = {k: v for k, v in rfqi.items() if k != "tv_floor_clip"}  # a key written before the option existed
    assert offline_method_key(dict(rfqi, tv_floor_clip=False)) == offline_method_key(old)
    for other in (dict(robust=False), dict(k_samples=4), dict(tv_floor="zero"), dict(tv_floor="batch")):
        assert offline_method_key(dict(rfqi, **other)) == offline_method_key(dict(old, **other)), other
