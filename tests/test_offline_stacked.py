"""Stacked training of S runs: batched layers, StackedOfflineTrainer == S sequential OfflineTrainer runs."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_dr.modules import StackedMLP, stack_linears
from torchrl_dr.modules import ActionVAE, DualNetwork, PerturbationActor, TwinCritic
from torchrl_dr.objectives import FQILoss, RFQILoss
from torchrl_dr.trainers import OfflineTrainer, memmap_replay_buffer
from torchrl_dr.trainers.offline_stacked import StackedOfflineTrainer


def _data(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    act = torch.rand(n, 1, generator=g) * 4 - 2
    nxt = obs + 0.1 * act + 0.05 * torch.randn(n, 3, generator=g)
    reward = -(nxt.square().sum(-1, keepdim=True)).clamp_max(16.0)
    return TensorDict({
        "observation": obs, "action": act, ("next", "observation"): nxt, ("next", "reward"): reward,
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "terminated"): torch.rand(n, 1, generator=g) < 0.05,
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])


def _loss(robust: bool, seed: int, rho: float = 0.3, gamma: float = 0.99):
    torch.manual_seed(seed)
    nets = {
        "vae_network": ActionVAE(3, 1, hidden=(32, 32)),
        "actor_network": PerturbationActor(3, 1, hidden=(24, 16)),
        "qvalue_network": TwinCritic(3, 1, hidden=(24, 16)),
    }
    kw = dict(action_bounds=([-2.0], [2.0]), reward_bounds=(-16.0, 0.0), seed=seed, gamma=gamma,
              num_target_actions=4, **nets)
    if robust:
        return RFQILoss(3, 1, divergence="tv", rho=rho, sample_mode="single",
                        dual_network=DualNetwork(3, 1, 1 / (1 - gamma), hidden=(16, 16)), **kw)
    return FQILoss(3, 1, **kw)


def test_batched_mlp_equals_each_runs_mlp() -> None:
    torch.manual_seed(0)
    mlps = [nn.Sequential(nn.Linear(5, 7), nn.ReLU(), nn.Linear(7, 3)) for _ in range(4)]
    stacked = StackedMLP.from_modules(mlps)
    x = torch.randn(4, 6, 5)
    out = stacked(x)
    for s, m in enumerate(mlps):
        assert torch.allclose(out[s], m(x[s]), atol=1e-6)
    # ensemble layers contribute their heads as consecutive maps
    critics = [TwinCritic(2, 1, hidden=(8,)) for _ in range(3)]
    sc = StackedMLP.from_modules(critics)
    assert sc.num_runs == 6
    with pytest.raises(ValueError, match="different depths"):
        StackedMLP.from_modules([mlps[0], nn.Sequential(nn.Linear(5, 3))])
    with pytest.raises(ValueError, match="differ in shape"):
        stack_linears([nn.Linear(5, 3), nn.Linear(4, 3)])


def _sequential_q(tmp_path: Path, losses, seeds, datasets, updates: int, **trainer_kw) -> list[float]:
    """Final critic loss of ``OfflineTrainer(seed=s)`` on each loss / dataset in turn (the reference runs)."""
    out_q = []
    for s, loss, d in zip(seeds, losses, datasets):
        rb = memmap_replay_buffer(tmp_path / f"rb{s}", max_size=d.shape[0], data=d)
        trainer = OfflineTrainer(loss, rb, total_updates=updates, progress_bar=False, seed=s, **trainer_kw)
        for _ in range(updates):
            out = trainer.step()
        out_q.append(out["loss_qvalue"].item())
    return out_q


@pytest.mark.parametrize("robust", [False, True])
def test_stacked_runs_follow_sequential_runs(tmp_path: Path, robust: bool) -> None:
    """Run s of a stacked training == OfflineTrainer(seed=s) on the loss built with seed s (float rounding).

    Also the statistics across the runs agree, which a shared-parameter implementation fails (its
    runs would coincide: zero spread)."""
    seeds, rhos, updates = [0, 1, 2, 3], [0.1, 0.3, 0.5, 0.9], 12
    data = _data(500)
    losses = [_loss(robust, s, rho) for s, rho in zip(seeds, rhos)]
    fresh = [copy.deepcopy(l) for l in losses]
    seq_q = _sequential_q(tmp_path, losses, seeds, [data] * len(seeds), updates, batch_size=32, lr=1e-3, tau=0.005)
    vec = StackedOfflineTrainer(fresh, data, seeds, batch_size=32, lr=1e-3, tau=0.005)
    out = vec.train(updates)
    assert out.batch_size == torch.Size([4]) and vec.updates == updates
    assert torch.allclose(out["loss_qvalue"], torch.tensor(seq_q), rtol=1e-4, atol=1e-6)
    vec.write_back()
    for seq, stacked in zip(losses, fresh):
        a, b = seq.state_dict(), stacked.state_dict()
        for key, value in a.items():
            if isinstance(value, torch.Tensor) and value.is_floating_point():
                # atol: Adam turns the batched matmuls' rounding into ~1e-6 steps where a gradient is
                # near 0 (1.2e-6 on one of 1024 VAE weights on one host); the weights move ~7e-3
                assert torch.allclose(value, b[key], rtol=1e-4, atol=1e-5), key
        assert torch.equal(seq.generator.get_state(), stacked.generator.get_state())
    # the runs differ, as sequential runs do: same spread of the final critic losses
    q = out["loss_qvalue"]
    assert q.std() > 0.05 * q.abs().mean()
    assert abs(q.std().item() - torch.tensor(seq_q).std().item()) < 1e-3 * q.abs().mean().item()


def test_same_seeds_same_results_and_write_back_without_training_is_identity() -> None:
    data = _data(300)
    outs = []
    for _ in range(2):
        vec = StackedOfflineTrainer([_loss(True, s) for s in (5, 6)], data, [5, 6], batch_size=16)
        outs.append(vec.train(5))
    assert all(torch.equal(outs[0][k], outs[1][k]) for k in outs[0].keys())
    losses = [_loss(False, s) for s in (1, 2)]
    before = [copy.deepcopy(l.state_dict()) for l in losses]
    StackedOfflineTrainer(losses, data, [1, 2]).write_back()
    for b, l in zip(before, losses):
        after = l.state_dict()
        assert all(torch.equal(v, after[k]) for k, v in b.items() if isinstance(v, torch.Tensor))


def test_per_run_logs_have_the_offline_trainer_layout(tmp_path: Path) -> None:
    data = _data(200)
    dirs = [tmp_path / "a", tmp_path / "b"]
    vec = StackedOfflineTrainer([_loss(False, s) for s in (0, 1)], data, [0, 1], batch_size=16,
                                   log_dirs=dirs, exp_name="train", log_every=2)
    vec.train(4)
    for d in dirs:
        rows = (d / "train" / "scalars" / "loss_qvalue.csv").read_text().splitlines()
        assert [int(float(r.split(",")[0])) for r in rows] == [2, 4]
    a = (dirs[0] / "train" / "scalars" / "loss_qvalue.csv").read_text()
    b = (dirs[1] / "train" / "scalars" / "loss_qvalue.csv").read_text()
    assert a != b


def test_bad_runs_and_data_raise() -> None:
    data = _data(100)
    with pytest.raises(ValueError, match="all runs must use"):
        StackedOfflineTrainer([_loss(False, 0), _loss(True, 1)], data, [0, 1])
    with pytest.raises(ValueError, match="one seed per run"):
        StackedOfflineTrainer([_loss(False, 0), _loss(False, 1)], data, [0])
    other = _loss(False, 1)
    other.lmbda = 0.5
    with pytest.raises(ValueError, match="share lmbda"):
        StackedOfflineTrainer([_loss(False, 0), other], data, [0, 1])
    other = _loss(False, 1)
    other.actor_network.phi = 0.2
    with pytest.raises(ValueError, match="share phi"):
        StackedOfflineTrainer([_loss(False, 0), other], data, [0, 1])
    custom = _loss(False, 0)
    custom.vae_network = nn.Sequential(custom.vae_network)
    with pytest.raises(ValueError, match="default ActionVAE"):
        StackedOfflineTrainer([custom], data, [0])
    bad = data.clone()
    bad["observation"][3, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        StackedOfflineTrainer([_loss(False, 0)], bad, [0])
    bad = data.clone()
    bad["next", "reward"][0] = 5.0
    with pytest.raises(ValueError, match="outside reward_bounds"):
        StackedOfflineTrainer([_loss(False, 0)], bad, [0])
    with pytest.raises(ValueError, match="sample_mode='single'"):
        StackedOfflineTrainer([RFQILoss(3, 1, divergence="kl", rho=0.3, sample_mode="k_samples",
                                           action_bounds=([-2.0], [2.0]), reward_bounds=(-16.0, 0.0))], data, [0])


def test_per_run_datasets_follow_sequential_runs_on_their_own_data(tmp_path: Path) -> None:
    """A seed sweep: each run trains on its own dataset (sizes differ), as OfflineTrainer on that dataset."""
    datasets, seeds, updates = [_data(300, seed=10), _data(450, seed=11)], [3, 4], 8
    losses = [_loss(True, s) for s in seeds]
    fresh = [copy.deepcopy(l) for l in losses]
    seq = _sequential_q(tmp_path, losses, seeds, datasets, updates, batch_size=16)
    vec = StackedOfflineTrainer(fresh, datasets, seeds, batch_size=16)
    out = vec.train(updates)
    assert torch.allclose(out["loss_qvalue"], torch.tensor(seq), rtol=1e-4, atol=1e-6)
    # the one shared dataset instead gives other numbers
    other = StackedOfflineTrainer([_loss(True, s) for s in seeds], datasets[0], seeds, batch_size=16).train(updates)
    assert not torch.allclose(other["loss_qvalue"][1], out["loss_qvalue"][1], rtol=1e-3)
    with pytest.raises(ValueError, match="one dataset for all runs or one per run"):
        StackedOfflineTrainer([_loss(True, s) for s in seeds], datasets + datasets[:1], seeds)


def _pendulum_data(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor([-3.14, -8.0]), torch.tensor([3.14, 8.0])
    obs = lo + (hi - lo) * torch.rand(n, 2, generator=g)
    nxt = (obs + 0.2 * torch.randn(n, 2, generator=g)).clamp(lo, hi)
    return TensorDict({
        "observation": obs, "action": torch.rand(n, 1, generator=g) * 4 - 2, ("next", "observation"): nxt,
        ("next", "reward"): -16.0 * torch.rand(n, 1, generator=g),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])


@pytest.mark.parametrize("robust", [False, True])
def test_pipeline_losses_with_angle_features_and_hard_targets_follow_sequential_runs(tmp_path: Path, robust: bool) -> None:
    """The pipeline's own losses (build_loss: angle features (cos, sin), the default hard target copies)."""
    from torchrl_dr.pipeline.stages.offline import build_loss

    method = {"robust": robust, "rho": 0.4, "divergence": "tv", "k_samples": 0, "tv_target": "closed_form",
              "tv_floor": "batch"}
    algo = {"gamma": 0.99, "angle_features": True}
    env = {"name": "pendulum"}
    seeds, updates, period = [3, 4], 11, 4
    data = _pendulum_data(400)

    def losses():
        out = []
        for s in seeds:
            torch.manual_seed(s)
            out.append(build_loss(method, algo, env, s))
        return out

    seq, fresh = losses(), losses()
    assert seq[0].angle_dims == (0,)
    seq_q = _sequential_q(tmp_path, seq, seeds, [data] * len(seeds), updates, batch_size=16, lr=1e-3, tau=None,
                          target_update="hard", target_update_period=period)
    vec = StackedOfflineTrainer(fresh, data, seeds, batch_size=16, lr=1e-3, target_update="hard",
                                   target_update_period=period)
    out = vec.train(updates)
    assert torch.allclose(out["loss_qvalue"], torch.tensor(seq_q), rtol=1e-4, atol=1e-6)
    vec.write_back()
    for a, b in zip(seq, fresh):
        sa, sb = a.state_dict(), b.state_dict()
        for key, value in sa.items():
            if isinstance(value, torch.Tensor) and value.is_floating_point():
                # float rounding of batched vs single matmuls, amplified by Adam's m / sqrt(v) where the
                # gradient is near 0: measured <= 1e-5 after 11 updates; 1e-4 is a tenth of lr
                assert (value - sb[key]).abs().max() < 1e-4, key


@pytest.mark.parametrize("tv_target", ["closed_form", "dual_clamped"])
@pytest.mark.parametrize("clip", [False, True])
def test_state_sample_floor_follows_sequential_runs(tmp_path: Path, tv_target: str, clip: bool) -> None:
    """tv_floor="state_sample" (the pipeline's default): each run's m over its own fixed state sample,
    refreshed every floor_every updates with the target nets, as RFQILoss computes it (projected onto
    [0, gamma / (1 - gamma)] with floor_clip, as the loss does)."""
    seeds, updates, rhos = [3, 4], 9, [0.2, 0.5]

    def losses():
        out = []
        for s, rho in zip(seeds, rhos):
            torch.manual_seed(s)
            nets = {"vae_network": ActionVAE(3, 1, hidden=(32, 32)), "actor_network": PerturbationActor(3, 1, hidden=(24, 16)),
                    "qvalue_network": TwinCritic(3, 1, hidden=(24, 16))}
            out.append(RFQILoss(3, 1, divergence="tv", rho=rho, sample_mode="single", tv_target=tv_target,
                                tv_floor="state_sample", floor_quantile=0.1, floor_states=64, floor_every=4,
                                floor_clip=clip,
                                observation_bounds=([-3.0] * 3, [3.0] * 3), action_bounds=([-2.0], [2.0]),
                                reward_bounds=(-16.0, 0.0), seed=s, gamma=0.99, num_target_actions=4, **nets))
        return out

    data = _data(300)
    seq, fresh = losses(), losses()
    floors = []  # the sequential floor of run 0 at every update (it changes at the refreshes)
    for s, loss in zip(seeds, seq):
        rb = memmap_replay_buffer(tmp_path / f"rb{s}", max_size=data.shape[0], data=data)
        trainer = OfflineTrainer(loss, rb, total_updates=updates, progress_bar=False, seed=s, batch_size=16)
        run = [trainer.step() for _ in range(updates)]
        floors.append(torch.stack([o["tv_floor_value"] for o in run]))
    vec = StackedOfflineTrainer(fresh, data, seeds, batch_size=16)
    vec_floors = torch.stack([vec.step()["tv_floor_value"] for _ in range(updates)], 1)  # [S, updates]
    assert torch.allclose(vec_floors, torch.stack(floors), rtol=1e-4, atol=1e-5)
    if clip:  # the fresh critics sit below 0 on most of the box: the projection holds m at 0
        assert (vec_floors == 0).all() and vec.floor_clip
    else:
        assert (vec_floors < 0).any()  # what the clip would have lifted
        assert len(set(vec_floors[0].tolist())) > 1  # refreshed within the run (updates 1, 5, 9)
        assert not torch.allclose(vec_floors[0], vec_floors[1])  # each run its own sample and discount-scaled V
    vec.write_back()
    for a, b in zip(seq, fresh):
        assert b._floor_age == a._floor_age == 1
        assert abs(b._floor_value - a._floor_value) <= 1e-4 * max(1.0, abs(a._floor_value))
        assert abs(b.state_sample_floor() - a.state_sample_floor()) <= 1e-3


def test_state_sample_floor_runs_must_share_the_floor_settings() -> None:
    def loss(seed: int, **kw):
        torch.manual_seed(seed)
        return RFQILoss(3, 1, divergence="tv", rho=0.3, sample_mode="single", tv_target="closed_form",
                        tv_floor="state_sample", observation_bounds=([-3.0] * 3, [3.0] * 3),
                        action_bounds=([-2.0], [2.0]), reward_bounds=(-16.0, 0.0), seed=seed,
                        vae_network=ActionVAE(3, 1, hidden=(8,)), actor_network=PerturbationActor(3, 1, hidden=(8,)),
                        qvalue_network=TwinCritic(3, 1, hidden=(8,)), **kw)

    data = _data(50)
    with pytest.raises(ValueError, match="floor_every"):
        StackedOfflineTrainer([loss(0, floor_every=4), loss(1, floor_every=5)], data, [0, 1])
    with pytest.raises(ValueError, match="floor_quantile"):
        StackedOfflineTrainer([loss(0), loss(1, floor_quantile=0.2)], data, [0, 1])
    with pytest.raises(ValueError, match="floor sample size"):
        StackedOfflineTrainer([loss(0, floor_states=32), loss(1, floor_states=16)], data, [0, 1])
    started = loss(1)
    started.refresh_floor()
    with pytest.raises(ValueError, match="same floor schedule"):
        StackedOfflineTrainer([loss(0), started], data, [0, 1])
