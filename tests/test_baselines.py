"""SAC baseline: a killed and resumed run equals an uninterrupted one, from a full or a compact
(carried) checkpoint; checkpoints are checked."""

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


def _train(steps, system="pendulum", **kw):
    torch.manual_seed(0)
    env = SimulatorEnv(make_simulator(system), seed=0)
    actor, info = train_sac(env, steps, **KW, **kw)
    return env, actor, info


def _actions(actor):
    obs = torch.linspace(-1, 1, 20).reshape(10, 2)  # Pendulum's (theta, theta_dot)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(TensorDict({"observation": obs}, [10]))["action"]


def _kill_at(step):
    def kill(line):
        if int(line.split()[1].split("/")[0]) >= step:
            raise Killed(line)
    return kill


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


@pytest.mark.parametrize("system", ["pendulum", "reacher"])
def test_compact_checkpoint_resumes_bit_identically_and_a_foreign_one_is_refused(tmp_path, system):
    """A checkpoint whose buffer is kept as its actions (the carried form) resumes to the uninterrupted run."""
    from torchrl_dr.trainers.sac_replay_log import compact_sac_checkpoint

    ref_env, ref_actor, ref_info = _train(200, system)
    ck, compact = tmp_path / "sac.pt", tmp_path / "carried" / "sac.pt"
    with pytest.raises(Killed):
        _train(200, system, checkpoint_path=ck, checkpoint_every=50, progress=_kill_at(120))
    compact.parent.mkdir()
    made = compact_sac_checkpoint(ck, compact)
    assert made["steps"] == made["transitions"] == 100
    assert made["bytes"] < ck.stat().st_size
    assert "replay_buffer" not in torch.load(compact, weights_only=True)
    # compacting a compact checkpoint keeps it; a checkpoint cannot be its own output
    assert compact_sac_checkpoint(compact, tmp_path / "again.pt")["transitions"] == 100
    with pytest.raises(ValueError, match="is the checkpoint itself"):
        compact_sac_checkpoint(ck, ck)
    env, actor, info = _train(200, system, checkpoint_path=compact, checkpoint_every=50)
    for key, value in ref_actor.state_dict().items():
        torch.testing.assert_close(actor.state_dict()[key], value, rtol=0, atol=0)
    assert info.pop("replay_regenerated") == {"transitions": 100, "exact": True, "max_rel_sum_diff": 0.0}
    assert {k: v for k, v in info.items() if k != "update_s"} == {k: v for k, v in ref_info.items() if k != "update_s"}
    # the replay's own queries are not counted: 200 in all, as uninterrupted
    assert env.simulator.num_queries == ref_env.simulator.num_queries == 200
    # the resumed run's own later checkpoints are full ones again, and record how its buffer was rebuilt
    later = torch.load(compact, weights_only=True)
    assert "replay_buffer" in later and later["replay_regenerated"]["exact"] is True
    # the same log on an env of another seed rebuilds another buffer: refused, naming the checkpoint
    with pytest.raises(Killed):
        _train(200, system, checkpoint_path=tmp_path / "b.pt", checkpoint_every=50, progress=_kill_at(120))
    compact_sac_checkpoint(tmp_path / "b.pt", compact)
    torch.manual_seed(0)
    with pytest.raises(ValueError, match=r"sac.pt: replaying its 100 actions does not rebuild"):
        train_sac(SimulatorEnv(make_simulator(system), seed=1), 200, checkpoint_path=compact,
                  checkpoint_every=50, **KW)


def test_a_buffer_that_evicted_transitions_cannot_be_compacted(tmp_path):
    from torchrl_dr.trainers.sac_replay_log import compact_sac_checkpoint

    ck = tmp_path / "sac.pt"
    torch.manual_seed(0)
    train_sac(SimulatorEnv(make_simulator("pendulum"), seed=0), 120, checkpoint_path=ck, checkpoint_every=50,
              **{**KW, "buffer_size": 60})
    with pytest.raises(ValueError, match=r"holds 60 of the 100 transitions written in 100 steps \(buffer_size 60\)"):
        compact_sac_checkpoint(ck, tmp_path / "compact.pt")


def test_a_rebuilt_buffer_that_differs_only_by_rounding_is_accepted_and_said_so(tmp_path):
    """Another machine's kernels may round otherwise: a digest mismatch with equal sums resumes, marked inexact."""
    from torchrl_dr.checkpointing import save_atomic
    from torchrl_dr.trainers.sac_replay_log import SUM_RTOL, compact_sac_checkpoint

    _, ref_actor, _ = _train(200)
    ck, compact = tmp_path / "sac.pt", tmp_path / "compact.pt"
    with pytest.raises(Killed):
        _train(200, checkpoint_path=ck, checkpoint_every=50, progress=_kill_at(120))
    compact_sac_checkpoint(ck, compact)
    blob = torch.load(compact, weights_only=True)
    obs = blob["replay_log"]["digest"]["observation"]
    obs["sha256"] = "0" * 64  # as if rounded otherwise ...
    obs["sum"] += 0.5 * SUM_RTOL * obs["abs_sum"]  # ... by less than the tolerance
    save_atomic(blob, compact)
    _, actor, info = _train(200, checkpoint_path=compact, checkpoint_every=50)
    assert info["replay_regenerated"]["exact"] is False
    assert info["replay_regenerated"]["max_rel_sum_diff"] == pytest.approx(0.5 * SUM_RTOL, rel=1e-3)
    for key, value in ref_actor.state_dict().items():  # the buffer itself is the same here
        torch.testing.assert_close(actor.state_dict()[key], value, rtol=0, atol=0)
    obs["sum"] += 2 * SUM_RTOL * obs["abs_sum"]  # beyond it: refused
    save_atomic(blob, compact)
    with pytest.raises(ValueError, match=r"largest relative difference of an entry's sum 2\.5e-06"):
        _train(200, checkpoint_path=compact, checkpoint_every=50)


def test_compacting_refuses_what_is_not_a_single_run_sac_checkpoint(tmp_path):
    from torchrl_dr.checkpointing import save_atomic
    from torchrl_dr.trainers.sac_replay_log import compact_sac_checkpoint

    other = tmp_path / "other.pt"
    save_atomic({"settings": {}, "steps": 3, "td": {}, "env_rng": None}, other)
    with pytest.raises(ValueError, match=r"other.pt lacks the entries \['replay_buffer'\]"):
        compact_sac_checkpoint(other, tmp_path / "out.pt")
    with pytest.raises(ValueError, match="does not exist"):
        compact_sac_checkpoint(tmp_path / "missing.pt", tmp_path / "out.pt")
