"""``value_clip``: V(s') projected onto [0, 1 / (1 - gamma)] in every backup (FQI, RFQI, stacked runs)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_dr.modules import ActionVAE, PerturbationActor, TwinCritic
from torchrl_dr.objectives import FQILoss, RFQILoss
from torchrl_dr.trainers import OfflineTrainer, StackedOfflineTrainer
from torchrl_dr.trainers.offline import memmap_replay_buffer

# Pendulum's boxes, rewards in R_BOUNDS = [0, 1] (tests/ is on sys.path under pytest)
from test_offline_repairs import A_BOUNDS, R_BOUNDS, S_BOUNDS, _batch  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

GAMMA = 0.9  # value range [0, 10]


def _critic(shift: float, seed: int = 0, spread: float = 1.0) -> TwinCritic:
    """A default critic moved by ``shift`` (its last bias) and widened by ``spread`` (its last weights)."""
    torch.manual_seed(seed)
    critic = TwinCritic(2, 1, hidden=(16, 16))
    with torch.no_grad():
        critic.layers[-1].weight *= spread
        critic.layers[-1].bias += shift
    return critic


def _loss(shift: float, clip: bool, robust: bool = False, mode: str = "single", seed: int = 0, spread: float = 1.0):
    torch.manual_seed(seed)
    nets = {"vae_network": ActionVAE(2, 1, hidden=(16, 16)), "actor_network": PerturbationActor(2, 1, hidden=(16, 16)),
            "qvalue_network": _critic(shift, seed, spread)}
    kw = dict(action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS, gamma=GAMMA,
              sample_mode=mode, value_clip=clip, seed=seed, num_target_actions=4, **nets)
    if robust:
        return RFQILoss(2, 1, divergence="tv", rho=0.3, tv_target="closed_form", tv_floor="state_sample",
                        floor_states=32, **kw)
    return FQILoss(2, 1, **kw)


def _mapped_reward(batch: TensorDict, key: str = "reward") -> torch.Tensor:
    return (batch["next", key].squeeze(-1) - R_BOUNDS[0]) / (R_BOUNDS[1] - R_BOUNDS[0])


@pytest.mark.parametrize("shift, v_clipped", [(500.0, 1 / (1 - GAMMA)), (-500.0, 0.0)])
@pytest.mark.parametrize("mode", ["single", "k_samples"])
def test_backups_of_a_critic_outside_the_range_are_projected_onto_it(shift: float, v_clipped: float, mode: str) -> None:
    k = 3 if mode == "k_samples" else None
    batch = _batch(64, k=k)
    clipped, raw = _loss(shift, True, mode=mode), _loss(shift, False, mode=mode)
    reward = _mapped_reward(batch) if k is None else _mapped_reward(batch, "reward_samples").mean(-1)
    want = reward + GAMMA * v_clipped
    assert torch.allclose(clipped.backup_target(batch), want, atol=1e-4)
    assert (clipped.backup_target(batch) - raw.backup_target(batch)).abs().min() > 100  # raw is far outside
    out = clipped(batch)
    assert out["value_clip_fraction"].item() == 1.0 and "value_clip_fraction" not in raw(batch).keys()
    assert 0.0 <= out["target_value"].item() <= 1 / (1 - GAMMA)


def test_backups_inside_the_range_are_unchanged() -> None:
    batch = _batch(64)
    clipped, raw = _loss(5.0, True), _loss(5.0, False)  # V(s') near 5, inside [0, 10]
    assert torch.equal(clipped.backup_target(batch), raw.backup_target(batch))
    assert clipped(batch)["value_clip_fraction"].item() == 0.0


def test_robust_targets_use_the_projected_backups() -> None:
    batch = _batch(64)
    loss = _loss(500.0, True, robust=True)
    target = loss.backup_target(batch)
    y = _mapped_reward(batch) + GAMMA / (1 - GAMMA)
    m = loss.state_sample_floor()  # gamma * the (floor-clipped) minimum of V over S: gamma * 10 here
    assert m == pytest.approx(GAMMA / (1 - GAMMA), rel=1e-5)
    assert torch.allclose(target, y - 0.3 * (y - m).clamp_min(0.0), atol=1e-4)
    assert target.max() <= 1 / (1 - GAMMA) + 1e-5


def test_value_clip_needs_reward_bounds() -> None:
    with pytest.raises(ValueError, match="value_clip=True needs reward_bounds"):
        FQILoss(2, 1, action_bounds=A_BOUNDS, value_clip=True)


@pytest.mark.parametrize("robust", [False, True])
def test_stacked_runs_project_as_the_sequential_runs_do(tmp_path: Path, robust: bool) -> None:
    """Run s of a stacked training with value_clip follows OfflineTrainer(seed=s): same losses and projected shares."""
    seeds, shifts, updates = [3, 4], [10.0, 0.0], 6  # V(s') around the ends of [0, 10]: partly outside
    data = _batch(300, seed=1)
    seq = [_loss(sh, True, robust=robust, seed=s, spread=40.0) for s, sh in zip(seeds, shifts)]
    fresh = [_loss(sh, True, robust=robust, seed=s, spread=40.0) for s, sh in zip(seeds, shifts)]
    want_q, want_frac = [], []
    for s, loss in zip(seeds, seq):
        rb = memmap_replay_buffer(tmp_path / f"rb{s}", max_size=data.shape[0], data=data)
        trainer = OfflineTrainer(loss, rb, total_updates=updates, progress_bar=False, seed=s, batch_size=32)
        run = [trainer.step() for _ in range(updates)]
        want_q.append(torch.stack([o["loss_qvalue"] for o in run]))
        want_frac.append(torch.stack([o["value_clip_fraction"] for o in run]))
    vec = StackedOfflineTrainer(fresh, data, seeds, batch_size=32)
    assert vec.value_clip
    steps = [vec.step() for _ in range(updates)]
    got_q = torch.stack([o["loss_qvalue"] for o in steps], 1)
    got_frac = torch.stack([o["value_clip_fraction"] for o in steps], 1)
    assert torch.allclose(got_q, torch.stack(want_q), rtol=1e-4, atol=1e-5)
    assert torch.allclose(got_frac, torch.stack(want_frac), atol=1e-6)
    assert (got_frac > 0).all() and (got_frac < 1).all()  # the projection binds, on part of each batch


def test_stacked_runs_must_share_value_clip() -> None:
    with pytest.raises(ValueError, match="runs must share value_clip"):
        StackedOfflineTrainer([_loss(0.0, True, seed=3), _loss(0.0, False, seed=4)], _batch(50), [3, 4], batch_size=8)


def test_value_clip_enters_the_key_only_when_on_and_reaches_the_loss() -> None:
    from omegaconf import OmegaConf

    from torchrl_dr.config import MethodConfig, offline_method_key
    from torchrl_dr.pipeline.stages.offline import build_loss

    fqi = OmegaConf.to_container(OmegaConf.structured(MethodConfig(robust=False)))
    assert fqi["value_clip"] is False
    old = {k: v for k, v in fqi.items() if k != "value_clip"}  # a key written before the option existed
    assert offline_method_key(fqi) == offline_method_key(old)
    assert offline_method_key(dict(fqi, value_clip=True))["value_clip"] is True
    env, algo = {"name": "pendulum"}, {"gamma": 0.99, "angle_features": True}
    assert build_loss(dict(fqi, value_clip=True), algo, env, seed=0).value_clip
    assert not build_loss(old, algo, env, seed=0).value_clip
    assert build_loss(dict(fqi, robust=True, value_clip=True), algo, env, seed=0).value_clip
