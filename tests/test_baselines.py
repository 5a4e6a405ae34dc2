"""SAC baseline: a killed and resumed run equals an uninterrupted one; checkpoints are checked."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_dr.trainers.sac import train_sac
from torchrl_dr.envs import SimulatorEnv, make_simulator

KW = dict(num_envs=2, init_random_steps=40, frames_per_batch=20, batch_size=32, hidden=(32, 32))


class Killed(RuntimeError):
    pass


def _train(steps, **kw):
    torch.manual_seed(0)
    env = SimulatorEnv(make_simulator("pendulum"), seed=0)
    actor, info = train_sac(env, steps, **KW, **kw)
    return env, actor, info


def _actions(actor):
    obs = torch.linspace(-1, 1, 20).reshape(10, 2)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(TensorDict({"observation": obs}, [10]))["action"]


def test_killed_and_resumed_sac_equals_uninterrupted(tmp_path):
    ref_env, ref_actor, ref_info = _train(200)
    ck = tmp_path / "sac.pt"

    def kill(line):
        if int(line.split()[1].split("/")[0]) >= 120:
            raise Killed(line)

    with pytest.raises(Killed):
        _train(200, checkpoint_path=ck, checkpoint_every=50, progress=kill)
    assert ck.is_file()
    assert torch.load(ck, weights_only=True)["steps"] == 100
    env, actor, info = _train(200, checkpoint_path=ck, checkpoint_every=50)
    for key, value in ref_actor.state_dict().items():
        torch.testing.assert_close(actor.state_dict()[key], value, rtol=0, atol=0)
    torch.testing.assert_close(_actions(actor), _actions(ref_actor), rtol=0, atol=0)
    assert {k: v for k, v in info.items() if k != "update_s"} == {k: v for k, v in ref_info.items() if k != "update_s"}
    # the queries made before the kill are counted: 200 in all, as uninterrupted
    assert env.simulator.num_queries == ref_env.simulator.num_queries == 200


def test_sac_checkpoint_of_other_settings_or_corrupt_is_rejected(tmp_path):
    ck = tmp_path / "sac.pt"
    _train(100, checkpoint_path=ck, checkpoint_every=50)
    assert ck.is_file()
    with pytest.raises(ValueError, match="batch_size"):
        torch.manual_seed(0)
        train_sac(SimulatorEnv(make_simulator("pendulum"), seed=0), 100, checkpoint_path=ck,
                  checkpoint_every=50, **{**KW, "batch_size": 16})
    ck.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"sac.pt is corrupt \(truncated\)"):
        _train(100, checkpoint_path=ck, checkpoint_every=50)
    with pytest.raises(ValueError, match="checkpoint_every"):
        _train(120, checkpoint_every=0)
