"""experiments/carry.py: small finished artefacts and checkpoints survive a move to a fresh artefact dir."""

from __future__ import annotations

import io
import sys
import tarfile
from pathlib import Path

import pytest

from torchrl_dr.pipeline.artefacts import ArtefactStore, verify_artefact

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))
import archive  # noqa: E402
import carry  # noqa: E402


def _store(root: Path) -> ArtefactStore:
    """An artefact dir with a small and a large finished artefact, a checkpoint and an interrupted stage."""
    store = ArtefactStore(root, log=lambda _: None)

    def small(out: Path, work: Path) -> dict:
        (out / "actor.pt").write_bytes(b"a" * 100)
        (out / "logs").mkdir()
        (out / "logs" / "returns.csv").write_text("step,return\n1,-3.0\n")
        return {"queries": 0}

    def large(out: Path, work: Path) -> dict:
        (out / "model.pt").write_bytes(b"m" * 5000)
        return {"queries": 2000}

    store.run("behavior_model", {"steps": 10}, small)
    store.run("mvr", {"budget": 2000}, large)
    work = root / "offline_mvr_fqi-0123456789ab.work"
    work.mkdir()
    (work / "checkpoint.pt").write_bytes(b"c" * 200)
    (root / "dataset_model-0123456789ab.tmp").mkdir()
    (root / "dataset_model-0123456789ab.tmp" / "part.pt").write_bytes(b"d" * 10)
    return store


def test_save_carries_the_small_ones_and_restore_verifies_them(tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    _store(src)
    out = tmp_path / "carry.tar.xz"
    names, left_out, compacted = carry.save(src, out, max_file_mb=0.001)  # 1000 bytes: the 5000-byte model is left out
    small = next(p.name for p in src.iterdir() if p.name.startswith("behavior_model-"))
    big = next(p.name for p in src.iterdir() if p.name.startswith("mvr-"))
    assert names == [small, "offline_mvr_fqi-0123456789ab.work"] and compacted == []
    assert any(line.startswith(big) and "model.pt is 0.005 MB > 0.001 MB" in line for line in left_out)
    assert any(line.startswith("dataset_model-0123456789ab.tmp") for line in left_out)
    assert not any(".lock" in m for m in archive.read(out))

    restored, skipped = carry.restore(out, dst)
    assert restored == names and skipped == []
    assert verify_artefact(dst / small)[1] is None
    assert (dst / small / "logs" / "returns.csv").read_bytes() == (src / small / "logs" / "returns.csv").read_bytes()
    assert (dst / "offline_mvr_fqi-0123456789ab.work" / "checkpoint.pt").read_bytes() == b"c" * 200
    # the pipeline's store finds the restored artefact finished and does not recompute it
    calls = []
    art = ArtefactStore(dst, log=lambda _: None).run("behavior_model", {"steps": 10}, lambda o, w: calls.append(1))
    assert art.skipped and calls == []


def test_save_is_deterministic_and_restore_leaves_present_dirs_alone(tmp_path):
    src = tmp_path / "src"
    _store(src)
    a, b = tmp_path / "a.tar.xz", tmp_path / "b.tar.xz"
    carry.save(src, a)
    carry.save(src, b)
    assert a.read_bytes() == b.read_bytes()
    dst = tmp_path / "dst"
    work = dst / "offline_mvr_fqi-0123456789ab.work"
    work.mkdir(parents=True)
    (work / "checkpoint.pt").write_bytes(b"newer")
    restored, skipped = carry.restore(a, dst)
    assert "offline_mvr_fqi-0123456789ab.work" not in restored
    assert skipped and skipped[0].startswith("offline_mvr_fqi-0123456789ab.work")
    assert (work / "checkpoint.pt").read_bytes() == b"newer"


def test_restore_refuses_a_damaged_artefact(tmp_path):
    src = tmp_path / "src"
    _store(src)
    out = tmp_path / "carry.tar.xz"
    carry.save(src, out)
    members = archive.read(out)
    name = next(m for m in members if m.endswith("actor.pt"))
    members[name] = b"b" * 100  # same size, other bytes
    archive.write(out, members)
    dst = tmp_path / "dst"
    with pytest.raises(ValueError, match="does not verify"):
        carry.restore(out, dst)
    assert not (dst / name.split("/")[0]).exists()


def _tar(path: Path, name: str) -> None:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:xz") as tar:
        info = tarfile.TarInfo(name)
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    path.write_bytes(buf.getvalue())


@pytest.mark.parametrize("member", ["../escape/file", "loose_file"])
def test_restore_refuses_members_outside_a_directory(tmp_path, member):
    bad = tmp_path / "bad.tar.xz"
    _tar(bad, member)
    with pytest.raises(ValueError, match=repr(member).strip("'")):
        carry.restore(bad, tmp_path / "dst")


def test_bad_input_is_named(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        carry.select(tmp_path / "missing", 20)
    with pytest.raises(ValueError, match="--max-file-mb must be > 0, got 0"):
        carry.select(tmp_path, 0)
    with pytest.raises(ValueError, match="carry archive .* does not exist"):
        carry.restore(tmp_path / "none.tar.xz", tmp_path)
    with pytest.raises(SystemExit, match="carry.py restore: carry archive"):
        carry.main(["restore", str(tmp_path / "none.tar.xz"), str(tmp_path / "dst")])


def test_a_running_sac_stage_is_carried_compact_and_resumes_to_the_uninterrupted_run(tmp_path):
    """A SAC checkpoint above the limit goes as its actions; restored elsewhere, the run resumes bit-identically."""
    import torch

    from torchrl_dr.envs import SimulatorEnv, make_simulator
    from torchrl_dr.trainers.sac import train_sac

    kw = dict(num_envs=2, init_random_steps=40, frames_per_batch=20, batch_size=32, hidden=(8, 8),
              checkpoint_every=100)

    def train(steps, ck=None, stop_at=None):
        torch.manual_seed(0)

        def stop(line):
            if stop_at is not None and int(line.split()[1].split("/")[0]) >= stop_at:
                raise KeyboardInterrupt

        return train_sac(SimulatorEnv(make_simulator("pendulum"), seed=0), steps, checkpoint_path=ck,
                         progress=stop, **kw)[0]

    ref = train(800)
    src, dst = tmp_path / "src", tmp_path / "dst"
    work = src / "behavior_model-0123456789ab.work"
    work.mkdir(parents=True)
    with pytest.raises(KeyboardInterrupt):
        train(800, work / "sac_checkpoint.pt", stop_at=400)
    full = (work / "sac_checkpoint.pt").stat().st_size
    out = tmp_path / "carry.tar.xz"
    names, left_out, compacted = carry.save(src, out, max_file_mb=(full - 1) / 1e6)  # just below it
    assert names == [work.name] and left_out == []
    assert len(compacted) == 1 and compacted[0].startswith(f"{work.name}: sac_checkpoint.pt {full / 1e6:.3g} MB")
    # too small a limit even for the compact form: left out, named
    names, left_out, _ = carry.save(src, tmp_path / "none.tar.xz", max_file_mb=1e-3)
    assert names == [] and "even compact" in left_out[0]

    assert carry.restore(out, dst)[0] == [work.name]
    resumed = train(800, dst / work.name / "sac_checkpoint.pt")
    for key, value in ref.state_dict().items():
        torch.testing.assert_close(resumed.state_dict()[key], value, rtol=0, atol=0)
