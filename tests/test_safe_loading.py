"""Safe loading: artefacts and checkpoints are read with ``weights_only=True``; a planted pickle is refused.

A file whose pickle calls a function on load (an object with a malicious ``__reduce__``) is put
where the pipeline reads an artefact or a checkpoint; loading must raise a ``ValueError`` naming
the file, and the payload must never run.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from tensordict import NonTensorData, TensorDict

from torchrl_dr.checkpointing import (
    check_plain,
    load_checkpoint_dict,
    load_tensors,
    save_atomic,
    tensordict_from_plain,
    tensordict_to_plain,
)
from torchrl_dr.pipeline.stages import offline as offline_mod
from torchrl_dr.pipeline import stages
from torchrl_dr.data import load_dataset
from torchrl_dr.objectives import FQILoss
from torchrl_dr.trainers import OfflineTrainer, memmap_replay_buffer

ENV = {"name": "pendulum", "params": {}, "noise_std": 0.0}


class Payload:
    """Unpickling this writes ``marker``: what a planted artefact would do with ``weights_only=False``."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('payload ran')",))


def _plant(path: Path, marker: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": {"w": torch.zeros(2)}, "hidden": [4], "evil": Payload(marker)}, path)


def test_payload_would_run_with_unsafe_loading(tmp_path):
    """The planted file is a real payload: the unsafe load the safe loaders replaced runs it."""
    marker = tmp_path / "ran"
    _plant(tmp_path / "x.pt", marker)
    torch.load(tmp_path / "x.pt", weights_only=False)
    assert marker.read_text() == "payload ran"


@pytest.mark.parametrize("artefact", ["model.pt", "actor.pt", "loss.pt"])
def test_planted_artefact_is_refused_and_never_run(tmp_path, artefact):
    marker = tmp_path / "ran"
    art = tmp_path / "artefact"
    _plant(art / artefact, marker)
    (art / "method.json").write_text(json.dumps({
        "method": {"robust": False, "rho": 0.5, "divergence": "tv", "k_samples": 0},
        "algo": {"gamma": 0.99}, "env": ENV, "seed": 0}))
    load = {
        "model.pt": lambda: stages.load_gp_model(art, ENV),
        "actor.pt": lambda: stages.load_sac_actor(art, stages.build_simulator(ENV)),
        "loss.pt": lambda: offline_mod.load_offline_policy(art, ENV),
    }[artefact]
    with pytest.raises(ValueError, match=rf"{artefact} was refused: it holds objects other than tensors") as err:
        load()
    assert str(art / artefact) in str(err.value)
    assert "GLOBAL exec" in str(err.value)
    assert not marker.exists()


def test_planted_checkpoint_is_refused_and_never_run(tmp_path):
    marker = tmp_path / "ran"
    ck = tmp_path / "work" / "checkpoint.pt"
    _plant(ck, marker)
    with pytest.raises(ValueError, match="trainer checkpoint .*checkpoint.pt was refused"):
        load_checkpoint_dict(ck, ["updates"], "trainer checkpoint")
    n = 50
    data = TensorDict({
        "observation": torch.randn(n, 3), "action": torch.rand(n, 1) * 4 - 2,
        ("next", "observation"): torch.randn(n, 3), ("next", "reward"): -torch.rand(n, 1) * 16,
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool)}, [n])
    loss = FQILoss(3, 1, action_bounds=([-2.0], [2.0]), reward_bounds=(-16.3, 0.0), seed=0)
    rb = memmap_replay_buffer(tmp_path / "rb", max_size=100, data=data)
    trainer = OfflineTrainer(loss, rb, total_updates=2, batch_size=8, progress_bar=False,
                             checkpoint_dir=ck.parent, resume=True)
    with pytest.raises(ValueError, match="was refused"):
        trainer.train()
    assert not marker.exists()


def test_planted_pickle_in_a_memmap_dataset_is_refused(tmp_path):
    marker = tmp_path / "ran"
    data = TensorDict({"observation": torch.zeros(4, 2)}, batch_size=[4])
    data.set("evil", NonTensorData(Payload(marker), batch_size=[4]))
    data.memmap(tmp_path / "ds" / "storage")
    with pytest.raises(ValueError, match=r"dataset .*storage was refused: it holds pickled"):
        load_dataset(tmp_path / "ds")
    assert not marker.exists()


def test_truncated_and_garbage_files_are_not_called_unsafe(tmp_path):
    good = save_atomic({"w": torch.arange(1000.0)}, tmp_path / "good.pt")
    (tmp_path / "cut.pt").write_bytes(good.read_bytes()[:200])
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    for name in ("cut.pt", "junk.pt"):
        with pytest.raises(ValueError, match=rf"{name} could not be read .*truncated or corrupt"):
            load_tensors(tmp_path / name, "artefact")
    assert torch.equal(load_tensors(good)["w"], torch.arange(1000.0))


def test_save_atomic_refuses_objects_that_safe_loading_cannot_read(tmp_path):
    td = TensorDict({"a": torch.ones(3), ("next", "b"): torch.zeros(3, 2)}, batch_size=[3])
    with pytest.raises(TypeError, match=r"ck.pt.td is a tensordict._td.TensorDict"):
        save_atomic({"td": td}, tmp_path / "ck.pt")
    with pytest.raises(TypeError, match=r"ck.pt.m is a torch.nn.modules.linear.Linear"):
        save_atomic({"m": torch.nn.Linear(2, 2)}, tmp_path / "ck.pt")
    assert not (tmp_path / "ck.pt").exists()
    # stored as a plain dict it round-trips exactly, and loads with weights_only=True
    save_atomic({"td": tensordict_to_plain(td)}, tmp_path / "ck.pt")
    back = tensordict_from_plain(load_tensors(tmp_path / "ck.pt")["td"])
    assert back.batch_size == td.batch_size
    assert (back == td).all()
    check_plain(load_tensors(tmp_path / "ck.pt"))


def test_checkpoints_of_the_previous_format_still_resume(tmp_path):
    """MVR (version 1) and SAC checkpoints that stored TensorDicts themselves resume as before."""
    from torchrl_dr.trainers.sac import train_sac
    from torchrl_dr.collectors import MVRCollector
    from torchrl_dr.envs import SimulatorEnv, make_simulator
    from torchrl_dr.models import GPDynamicsModel

    def collector(**kw):
        sim = make_simulator("pendulum", noise_std=0.02)
        return sim, MVRCollector(sim, GPDynamicsModel.from_simulator(sim), 6, seed=5, num_candidates=64,
                                 progress=False, **kw)

    _, full = collector()
    full.run()
    ck = tmp_path / "mvr.pt"
    _, first = collector(checkpoint_path=ck, checkpoint_every=2)
    for i, _ in enumerate(first):
        if i == 2:
            break
    state = torch.load(ck, weights_only=True)
    state.update(version=1, transitions=tensordict_from_plain(state["transitions"]))
    torch.save(state, ck)  # as version 1 wrote it: a TensorDict, no integrity record
    ck.with_name("mvr.pt.sha256").unlink()
    sim, resumed = collector(checkpoint_path=ck, resume=True)
    resumed.run()
    assert sim.num_queries == 6 - state["num_queries"]
    assert (resumed.transitions == full.transitions).all()

    kw = dict(num_envs=2, init_random_steps=40, frames_per_batch=20, batch_size=32, hidden=(32, 32))
    sac_ck = tmp_path / "sac.pt"
    torch.manual_seed(0)
    train_sac(SimulatorEnv(make_simulator("pendulum"), seed=0), 100, checkpoint_path=sac_ck, checkpoint_every=50, **kw)
    blob = torch.load(sac_ck, weights_only=True)
    blob["td"] = tensordict_from_plain(blob["td"])
    torch.save(blob, sac_ck)
    sac_ck.with_name("sac.pt.sha256").unlink()
    torch.manual_seed(0)
    _, info = train_sac(SimulatorEnv(make_simulator("pendulum"), seed=0), 100, checkpoint_path=sac_ck,
                        checkpoint_every=50, **kw)
    assert info["env_steps"] == 100
