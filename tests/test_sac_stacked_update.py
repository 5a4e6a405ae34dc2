"""StackedSAC: one update equals TorchRL's SACLoss update; stacked runs equal separate runs."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_dr.trainers.sac import sac_loss_for_box
from torchrl_dr.trainers.offline import make_adam
from torchrl_dr.trainers.sac_stacked_update import StackedSAC

OBS, ACT = 8, 2


def _sac_loss(seed: int, low: float = -1.0, high: float = 1.0) -> SACLoss:
    """Built by torchrl_dr.trainers.sac.train_sac's own builder (small networks)."""
    torch.manual_seed(seed)
    return sac_loss_for_box(OBS, torch.full((ACT,), low), torch.full((ACT,), high), (32, 32), 0.99)[1]


def _batch(n: int, seed: int, low: float = -1.0, high: float = 1.0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": torch.randn(n, OBS, generator=g),
        "action": low + (high - low) * torch.rand(n, ACT, generator=g),
        ("next", "observation"): torch.randn(n, OBS, generator=g),
        ("next", "reward"): -torch.rand(n, 1, generator=g),
        ("next", "done"): torch.rand(n, 1, generator=g) < 0.1,
        ("next", "terminated"): torch.rand(n, 1, generator=g) < 0.1,
    }, [n])


def _stacked_inputs(batches: list[TensorDict]) -> tuple[torch.Tensor, ...]:
    return (torch.stack([b["observation"] for b in batches]), torch.stack([b["action"] for b in batches]),
            torch.stack([b["next", "reward"][:, 0] for b in batches]),
            torch.stack([b["next", "observation"] for b in batches]),
            torch.stack([b["next", "terminated"][:, 0] for b in batches]))


def _sacloss_update(loss: SACLoss, batch: TensorDict, noise_seed: int) -> TensorDict:
    opt = make_adam(loss.parameters(), 1e-3)
    upd = SoftUpdate(loss, tau=0.005)
    torch.manual_seed(noise_seed)
    out = loss(batch.clone())
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
    opt.zero_grad(set_to_none=True)
    total.backward()
    opt.step()
    upd.step()
    return out.detach()


@pytest.mark.parametrize("box", [(-1.0, 1.0), (-2.0, 3.0)])
def test_one_update_equals_sacloss_on_same_params_batch_and_noise(box) -> None:
    ref = _sac_loss(0, *box)
    lean_src = copy.deepcopy(ref)
    batch = _batch(64, 1, *box)
    out_ref = _sacloss_update(ref, batch, noise_seed=7)
    lean = StackedSAC.from_losses([lean_src], seeds=[7])
    out = lean.update(*_stacked_inputs([batch]))
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
        assert torch.allclose(out[key][0], out_ref[key], rtol=1e-5, atol=1e-6), key
    lean.write_back([lean_src])
    a, b = ref.state_dict(), lean_src.state_dict()
    for key, value in a.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            assert torch.allclose(value, b[key], rtol=1e-5, atol=1e-6), key


def test_stacked_runs_equal_separate_lean_runs_and_differ_from_each_other() -> None:
    seeds = [0, 1, 2, 3]
    batches = [[_batch(32, 100 * s + t) for t in range(5)] for s in seeds]
    single = []
    for s in seeds:
        lean = StackedSAC.from_losses([_sac_loss(s)], seeds=[s])
        for t in range(5):
            out = lean.update(*_stacked_inputs([batches[s][t]]))
        single.append(out["loss_qvalue"][0])
    stacked = StackedSAC.from_losses([_sac_loss(s) for s in seeds], seeds=seeds)
    for t in range(5):
        out = stacked.update(*_stacked_inputs([batches[s][t] for s in range(len(seeds))]))
    single = torch.stack(single)
    assert torch.allclose(out["loss_qvalue"], single, rtol=1e-4, atol=1e-6)
    assert single.std() > 0.01 * single.abs().mean()  # independent runs: they differ
    # same seeds, same results
    again = StackedSAC.from_losses([_sac_loss(s) for s in seeds], seeds=seeds)
    for t in range(5):
        out2 = again.update(*_stacked_inputs([batches[s][t] for s in range(len(seeds))]))
    assert all(torch.equal(out[k], out2[k]) for k in out.keys())
    assert stacked.act(torch.zeros(4, 3, OBS)).shape == (4, 3, ACT)


def test_bad_construction_raises() -> None:
    loss = _sac_loss(0)
    with pytest.raises(ValueError, match="one seed per run"):
        StackedSAC.from_losses([loss], seeds=[0, 1])
    with pytest.raises(ValueError, match="tau"):
        StackedSAC.from_losses([loss], seeds=[0], tau=0.0)
    with pytest.raises(ValueError, match="at least one"):
        StackedSAC.from_losses([], seeds=[])
    other = _sac_loss(0)
    other.loss_function = "smooth_l1"
    with pytest.raises(ValueError, match="loss_function"):
        StackedSAC.from_losses([other], seeds=[0])


def _train_pendulum(steps: int, **kw):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_dr.trainers.sac import train_sac
    from torchrl_dr.envs import SimulatorEnv, make_simulator

    torch.manual_seed(0)
    env = SimulatorEnv(make_simulator("pendulum"), seed=0)
    actor, info = train_sac(env, steps, num_envs=2, init_random_steps=40, frames_per_batch=20, batch_size=32,
                            hidden=(32, 32), **kw)
    obs = torch.linspace(-1, 1, 20).reshape(10, 2)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        actions = actor(TensorDict({"observation": obs}, [10]))["action"]
    return actor, info, actions


def test_train_sac_lean_follows_the_sacloss_run() -> None:
    """Same maths and the same global-RNG draws: the lean run tracks the SACLoss run (float rounding)."""
    ref_actor, ref_info, ref_actions = _train_pendulum(160)
    actor, info, actions = _train_pendulum(160, update_impl="lean")
    assert info["updates"] == ref_info["updates"] > 100
    init_actor, _, init_actions = _train_pendulum(40)  # no update yet: the untrained policy
    assert not torch.allclose(ref_actions, init_actions, atol=1e-3)  # training moved the policy
    torch.testing.assert_close(actions, ref_actions, rtol=1e-4, atol=1e-4)
    for key, value in ref_actor.state_dict().items():
        torch.testing.assert_close(actor.state_dict()[key], value, rtol=1e-3, atol=1e-4)
    with pytest.raises(ValueError, match="update_impl"):
        _train_pendulum(10, update_impl="fast")


def test_train_sac_lean_killed_and_resumed_equals_uninterrupted(tmp_path) -> None:
    class Killed(RuntimeError):
        pass

    ck = tmp_path / "sac.pt"
    _, ref_info, ref_actions = _train_pendulum(200, update_impl="lean")

    def kill(line: str) -> None:
        if line.startswith("SAC 120/"):
            raise Killed(line)

    with pytest.raises(Killed):
        _train_pendulum(200, update_impl="lean", checkpoint_path=ck, checkpoint_every=50, progress=kill)
    assert torch.load(ck, weights_only=False)["steps"] == 100
    _, info, actions = _train_pendulum(200, update_impl="lean", checkpoint_path=ck, checkpoint_every=50)
    torch.testing.assert_close(actions, ref_actions, rtol=0, atol=0)
    assert info["updates"] == ref_info["updates"]
    with pytest.raises(ValueError, match="update_impl"):  # a lean checkpoint is not resumed by SACLoss
        _train_pendulum(200, checkpoint_path=ck, checkpoint_every=50)


def test_bf16_autocast_update_stays_close_to_float32() -> None:
    batch = _stacked_inputs([_batch(64, 3)])
    ref = StackedSAC.from_losses([_sac_loss(0)], seeds=[1]).update(*batch)
    bf = StackedSAC.from_losses([_sac_loss(0)], seeds=[1], autocast_bf16=True)
    out = bf.update(*batch)
    for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
        assert torch.allclose(out[key], ref[key], rtol=5e-2, atol=1e-2), key
    assert not torch.equal(out["loss_qvalue"], ref["loss_qvalue"])  # bfloat16 was in effect
    assert all(p.dtype == torch.float32 for p in bf.parameters())
