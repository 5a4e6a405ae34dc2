"""OfflineTrainer: memmap buffer, progress, CSV logs, checkpoint + resume equals an uninterrupted run."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage

from torchrl_dr.modules import ActionVAE, PerturbationActor, TwinCritic
from torchrl_dr.objectives import FQILoss, RFQILoss
from torchrl_dr.trainers import OfflineTrainer, memmap_replay_buffer


def _data(n: int, k: int | None = None, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    data = {
        "observation": torch.randn(n, 3, generator=g),
        "action": torch.rand(n, 1, generator=g) * 4 - 2,
        ("next", "observation"): torch.randn(n, 3, generator=g),
        ("next", "reward"): -torch.rand(n, 1, generator=g) * 16,
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
    }
    if k is not None:
        data[("next", "observation_samples")] = torch.randn(n, k, 3, generator=g)
        data[("next", "reward_samples")] = -torch.rand(n, k, 1, generator=g) * 16
    return TensorDict(data, [n])


def _loss(robust: bool = False, seed: int = 0):
    torch.manual_seed(seed)
    nets = {
        "vae_network": ActionVAE(3, 1, hidden=(32, 32)),
        "actor_network": PerturbationActor(3, 1, hidden=(32, 32)),
        "qvalue_network": TwinCritic(3, 1, hidden=(32, 32)),
    }
    kw = dict(action_bounds=([-2.0], [2.0]), reward_bounds=(-16.3, 0.0), seed=seed, **nets)
    if robust:
        return RFQILoss(3, 1, divergence="tv", rho=0.3, sample_mode="single", **kw)
    return FQILoss(3, 1, **kw)


def _read_csv(path: Path) -> list[tuple[int, float]]:
    return [(int(float(a)), float(b)) for a, b in (line.split(",") for line in path.read_text().splitlines())]


def test_trains_from_a_million_slot_memmap_buffer(tmp_path: Path) -> None:
    rb = memmap_replay_buffer(tmp_path / "storage", max_size=1_000_000, data=_data(3000))
    assert isinstance(rb._storage, LazyMemmapStorage) and len(rb) == 3000
    assert any((tmp_path / "storage").rglob("*.memmap"))  # the data lives on disk
    loss = _loss()
    trainer = OfflineTrainer(
        loss, rb, total_updates=30, batch_size=64, log_dir=tmp_path / "logs", exp_name="fqi", log_every=10, progress_bar=True
    )
    before = [p.detach().clone() for p in loss.parameters()]
    metrics = trainer.train()
    assert trainer.updates == 30
    assert any(not torch.equal(a, b) for a, b in zip(before, loss.parameters()))
    assert set(metrics) >= {"loss_vae", "loss_qvalue", "loss_actor", "updates_per_second"}
    rows = _read_csv(tmp_path / "logs" / "fqi" / "scalars" / "loss_qvalue.csv")
    assert [s for s, _ in rows] == [10, 20, 30]
    # targets moved by SoftUpdate but lag behind the online critic
    online = loss.qvalue_network_params.flatten_keys()
    target = loss.target_qvalue_network_params.flatten_keys()
    assert all(not torch.equal(online[k], target[k]) for k in online.keys())


def test_resume_equals_uninterrupted_run(tmp_path: Path) -> None:
    data = _data(500, seed=1)

    def run(total: int, ckpt: Path, logs: Path, every: int) -> OfflineTrainer:
        rb = memmap_replay_buffer(ckpt.parent / f"rb_{ckpt.name}_{total}", max_size=1000, data=data)
        trainer = OfflineTrainer(
            _loss(robust=True, seed=3), rb, total_updates=total, batch_size=32, lr=1e-3, tau=0.05,
            log_dir=logs, exp_name="rfqi", log_every=5, checkpoint_dir=ckpt, checkpoint_every=every,
            progress_bar=False, seed=7,
        )
        trainer.train()
        return trainer

    full = run(20, tmp_path / "full", tmp_path / "logs_full", every=10)
    run(10, tmp_path / "split", tmp_path / "logs_split", every=0)  # stops at 10, checkpoint on exit
    # A crash after update 10 could have logged rows past the checkpoint; resume must drop them.
    stale = tmp_path / "logs_split" / "rfqi" / "scalars" / "loss_qvalue.csv"
    stale.write_text(stale.read_text() + "15,123.0\n")
    resumed = run(20, tmp_path / "split", tmp_path / "logs_split", every=0)
    assert resumed.updates == 20
    a = full.loss_module.state_dict()
    b = resumed.loss_module.state_dict()
    for key in a:
        if isinstance(a[key], torch.Tensor):
            assert torch.equal(a[key], b[key]), key
    assert _read_csv(stale) == _read_csv(tmp_path / "logs_full" / "rfqi" / "scalars" / "loss_qvalue.csv")


def test_same_seed_same_run_and_checkpoint_file(tmp_path: Path) -> None:
    results = []
    for i, seed in enumerate((0, 0, 1)):
        rb = memmap_replay_buffer(tmp_path / f"rb{i}", max_size=1000, data=_data(300))
        trainer = OfflineTrainer(_loss(), rb, total_updates=5, batch_size=16, progress_bar=False, seed=seed,
                                 checkpoint_dir=tmp_path / f"ck{i}")
        trainer.train()
        assert (tmp_path / f"ck{i}" / "checkpoint.pt").exists()
        results.append(torch.cat([p.detach().flatten() for p in trainer.loss_module.parameters()]))
    assert torch.equal(results[0], results[1])
    assert not torch.equal(results[0], results[2])


def test_bad_arguments_raise(tmp_path: Path) -> None:
    rb = memmap_replay_buffer(tmp_path / "rb", max_size=100, data=_data(50))
    with pytest.raises(ValueError, match="total_updates"):
        OfflineTrainer(_loss(), rb, total_updates=-1)
    with pytest.raises(ValueError, match="batch_size"):
        OfflineTrainer(_loss(), rb, total_updates=1, batch_size=0)
    with pytest.raises(ValueError, match="tau"):
        OfflineTrainer(_loss(), rb, total_updates=1, tau=1.5)
    with pytest.raises(ValueError, match="checkpoint_dir"):
        OfflineTrainer(_loss(), rb, total_updates=1, checkpoint_every=5)
    with pytest.raises(ValueError, match="LossModule"):
        OfflineTrainer(torch.nn.Linear(2, 2), rb, total_updates=1)
    with pytest.raises(ValueError, match="empty"):
        OfflineTrainer(_loss(), memmap_replay_buffer(tmp_path / "empty", max_size=10), total_updates=1)
    with pytest.raises(ValueError, match="max_size"):
        memmap_replay_buffer(tmp_path / "small", max_size=10, data=_data(20))


def test_end_to_end_on_pendulum_simulator(tmp_path: Path) -> None:
    """Data from the Pendulum simulator -> memmap buffer -> RFQI-TV -> policy rollout on SimulatorEnv."""
    from torchrl.envs.utils import check_env_specs

    from torchrl_dr.envs import SimulatorEnv, make_simulator

    sim = make_simulator("pendulum")
    g = torch.Generator().manual_seed(0)
    low, high = sim.state_bounds
    a_low, a_high = sim.action_bounds
    n = 2000
    s = low + (high - low) * torch.rand(n, sim.state_dim, generator=g, dtype=low.dtype)
    a = a_low + (a_high - a_low) * torch.rand(n, sim.action_dim, generator=g, dtype=a_low.dtype)
    s2 = sim.query(s, a, generator=g)
    r = sim.reward(s, a, s2)
    false = torch.zeros(n, 1, dtype=torch.bool)
    data = TensorDict(
        {
            "observation": s.float(), "action": a.float(), ("next", "observation"): s2.float(),
            ("next", "reward"): r.float().unsqueeze(-1), ("next", "done"): false, ("next", "terminated"): false,
            ("next", "truncated"): false,
        },
        [n],
    )
    rb = memmap_replay_buffer(tmp_path / "rb", max_size=1_000_000, data=data)
    torch.manual_seed(0)
    loss = RFQILoss(
        sim.state_dim, sim.action_dim, divergence="tv", rho=0.3, sample_mode="single",
        action_bounds=sim.action_bounds, observation_bounds=sim.state_bounds, reward_bounds=sim.reward_bounds,
        vae_network=ActionVAE(sim.state_dim, sim.action_dim, hidden=(32, 32)),
        actor_network=PerturbationActor(sim.state_dim, sim.action_dim, hidden=(32, 32)),
        qvalue_network=TwinCritic(sim.state_dim, sim.action_dim, hidden=(32, 32)),
    )
    OfflineTrainer(loss, rb, total_updates=20, batch_size=64, progress_bar=False).train()
    env = SimulatorEnv(sim, batch_size=(4,), seed=0)
    check_env_specs(env)
    rollout = env.rollout(15, loss.policy(seed=0))
    assert rollout.shape == (4, 15)
    actions = rollout["action"]
    assert (actions >= a_low).all() and (actions <= a_high).all()
    assert torch.isfinite(rollout["next", "reward"]).all()


def test_corrupt_or_foreign_checkpoint_raises(tmp_path: Path) -> None:
    rb = memmap_replay_buffer(tmp_path / "rb", max_size=100, data=_data(50))
    trainer = OfflineTrainer(_loss(), rb, total_updates=2, batch_size=8, progress_bar=False,
                             checkpoint_dir=tmp_path / "ck", resume=True)
    good = trainer.save_checkpoint()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:100])
    with pytest.raises(ValueError, match="truncated.pt could not be read"):
        trainer.load_checkpoint(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"updates": 3}, foreign)
    with pytest.raises(ValueError, match="lacks the entries"):
        trainer.load_checkpoint(foreign)
    with pytest.raises(ValueError, match="does not exist"):
        trainer.load_checkpoint(tmp_path / "missing.pt")
    good.write_bytes(b"not a checkpoint")  # train(resume=True) goes through the same check
    # the size / sha256 record that save_checkpoint wrote beside it catches the damage first
    with pytest.raises(ValueError, match=r"checkpoint.pt is corrupt \(truncated\)"):
        trainer.train()
