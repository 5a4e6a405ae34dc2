"""Storage faults: a full or failing disk ends the run naming the path; nothing partial is reused.

A write that fails mid-artefact (ENOSPC or EIO in a stage's own files, in ``meta.json``, in the
rename that publishes the artefact) raises an ``OSError`` of that errno naming the file; the
partial ``<dir>.tmp`` never counts as finished and the next run recomputes the artefact. A
checkpoint save that fails (a real ENOSPC from ``/dev/full``, or an injected one) leaves the
previous complete checkpoint (or none) and no temporary file, and the error names the checkpoint.
On the tiny smoke pipeline, a failed SAC checkpoint and a failed dataset ``meta.json`` each end
the run, and the next run resumes to the ``results.csv`` of an uninterrupted run, byte for byte.
A read-only or impossible ``artefact_dir`` is refused before any work.
"""

from __future__ import annotations

import errno
import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_dr import checkpointing
from torchrl_dr.checkpointing import load_tensors, save_atomic
from torchrl_dr.config import register_configs
from torchrl_dr.pipeline import artefacts
from torchrl_dr.pipeline.artefacts import ATTEMPT_PREFIX, ArtefactStore, check_artefact_root, verify_artefact
from torchrl_dr.pipeline.runner import run_pipeline

ROOT = Path(__file__).resolve().parent.parent
register_configs()


class Stage:
    """Writes a torch file and a raw data file; counts its runs."""

    def __init__(self) -> None:
        self.runs = 0

    def __call__(self, out: Path, work: Path) -> dict:
        self.runs += 1
        save_atomic({"w": torch.arange(32.0)}, out / "model.pt")
        (out / "data.bin").write_bytes(bytes(range(256)) * 8)
        return {"queries": 3}


def _full_disk_write(fail_on: str, code: int):
    """A ``Path.write_bytes`` / ``write_text`` that writes half of the data, then fails like a full disk."""
    real_bytes, real_text = Path.write_bytes, Path.write_text

    def write_bytes(self, data):
        if self.name == fail_on:
            real_bytes(self, data[: len(data) // 2])
            raise OSError(code, os.strerror(code))  # write(2) errors carry no file name
        return real_bytes(self, data)

    def write_text(self, data, *args, **kwargs):
        if self.name == fail_on:
            real_text(self, data[: len(data) // 2], *args, **kwargs)
            raise OSError(code, os.strerror(code))
        return real_text(self, data, *args, **kwargs)

    return write_bytes, write_text


@pytest.mark.parametrize("fail_on, code", [("data.bin", errno.ENOSPC), ("meta.json.part", errno.EIO)])
def test_failed_artefact_write_names_the_path_and_is_recomputed(tmp_path, monkeypatch, fail_on, code):
    store, stage = ArtefactStore(tmp_path / "art", log=lambda m: None), Stage()
    write_bytes, write_text = _full_disk_write(fail_on, code)
    with monkeypatch.context() as m:
        m.setattr(Path, "write_bytes", write_bytes)
        m.setattr(Path, "write_text", write_text)
        with pytest.raises(OSError) as err:
            store.run("mvr", {"budget": 5}, stage)
    final = store.path_for("mvr", {"budget": 5})
    assert err.value.errno == code
    assert final.name + ".tmp" in str(err.value) and "mvr" in str(err.value)
    assert not final.exists()  # nothing published; the partial files are only in <dir>.tmp
    assert (final.parent / (final.name + ".tmp")).is_dir()

    again = store.run("mvr", {"budget": 5}, stage)
    assert stage.runs == 2 and not again.skipped
    assert verify_artefact(again.path)[1] is None
    assert (again.path / "data.bin").read_bytes() == bytes(range(256)) * 8


def test_failed_publishing_rename_names_the_path_and_is_recomputed(tmp_path, monkeypatch):
    store, stage = ArtefactStore(tmp_path / "art", log=lambda m: None), Stage()
    final = store.path_for("mvr", {"budget": 5})
    real = os.replace

    def replace(src, dst, *args, **kwargs):
        if Path(dst) == final:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real(src, dst, *args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(artefacts.os, "replace", replace)
        with pytest.raises(OSError, match=r"Input/output error.*mvr") as err:
            store.run("mvr", {"budget": 5}, stage)
    assert err.value.errno == errno.EIO and str(final) + ".tmp" in str(err.value)
    assert not final.exists()
    assert (final.parent / (final.name + ".tmp") / "meta.json").exists()  # complete, but never published
    again = store.run("mvr", {"budget": 5}, stage)
    assert stage.runs == 2 and not again.skipped and verify_artefact(again.path)[1] is None


def _plant_full_device(path: Path, name: str) -> None:
    """Makes ``path.parent / name`` lead to ``/dev/full``: a real ENOSPC for whatever writes there."""
    (path.parent / name).symlink_to("/dev/full")


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("where", ["tensor file", "integrity record"])
def test_checkpoint_save_on_a_full_disk_keeps_the_previous_checkpoint(tmp_path, where):
    path = tmp_path / "ckpt.pt"
    save_atomic({"step": 1, "w": torch.ones(3)}, path)
    before = path.read_bytes()
    name = f"{path.name}.tmp{os.getpid()}" if where == "tensor file" else f"{path.name}.sha256.part{os.getpid()}"
    _plant_full_device(path, name)
    with pytest.raises(OSError) as err:
        save_atomic({"step": 2, "w": torch.zeros(1000)}, path)
    assert str(path) in str(err.value)
    assert err.value.errno in (errno.ENOSPC, errno.EIO)
    assert path.read_bytes() == before and load_tensors(path)["step"] == 1  # the previous one, accepted
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt", "ckpt.pt.sha256"]  # no partial file left
    save_atomic({"step": 3}, path)  # the disk has room again
    assert load_tensors(path)["step"] == 3


def test_first_checkpoint_save_on_a_full_disk_leaves_no_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "ckpt.pt"
    real = torch.save

    def partial_save(obj, f, *args, **kwargs):
        Path(f).write_bytes(b"PK\x03\x04partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(checkpointing.torch, "save", partial_save)
    with pytest.raises(OSError, match="No space left on device") as err:
        save_atomic({"step": 1}, path)
    monkeypatch.setattr(checkpointing.torch, "save", real)
    assert err.value.filename == str(path)
    assert list(path.parent.iterdir()) == []  # neither a checkpoint nor a record a resume could pick up


# ---------------------------------------------------------------- the pipeline


def _fi():
    spec = importlib.util.spec_from_file_location("fault_injection", ROOT / "benchmarks" / "fault_injection.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=smoke", *overrides])


@pytest.mark.timeout(600)
def test_pipeline_storage_faults_end_the_run_and_the_next_run_resumes_identically(tmp_path, monkeypatch):
    fi = _fi()
    cfg = _compose([*fi.CHECKPOINTS, *fi.TINY, "num_threads=1"])
    run_pipeline(cfg, tmp_path / "ref", log=lambda m: None)
    reference = (tmp_path / "ref" / "results.csv").read_bytes()
    run_dir = tmp_path / "run"

    # 1. the second checkpoint save of MVR+RFQI's training hits a full disk
    real_save = torch.save
    saves = []

    def save(obj, f, *args, **kwargs):
        if "checkpoint" in Path(f).name and Path(f).parent.name.startswith("offline_mvr_rfqi-"):
            saves.append(f)
            if len(saves) == 2:
                Path(f).write_bytes(b"PK\x03\x04partial")
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_save(obj, f, *args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(checkpointing.torch, "save", save)
        with pytest.raises(OSError, match="No space left on device") as err:
            run_pipeline(cfg, run_dir, log=lambda m: None)
    assert "checkpoint" in str(err.value) and "offline_mvr_rfqi-" in str(err.value)
    work = next((run_dir / "artefacts").glob("offline_mvr_rfqi-*.work"))
    # the first checkpoint and its record, nothing partial; beside them the failed attempt's cost record
    # and the fit's CSV logs (kept beside the checkpoints, rewound to them on resume)
    kept = sorted(p.name for p in work.iterdir() if not p.name.startswith(ATTEMPT_PREFIX) and p.name != "logs")
    assert len(kept) == 2 and kept[1] == kept[0] + ".sha256", kept
    assert len(list(work.glob(f"{ATTEMPT_PREFIX}*.json"))) == 1
    assert load_tensors(work / kept[0]) is not None

    # 2. resumed: MVR+RFQI goes on from its first checkpoint; FQI's artefact meta.json then hits an EIO
    _, write_text = _full_disk_write("meta.json.part", errno.EIO)
    lines: list[str] = []
    failing_meta_text = _only_under("offline_fqi-", write_text)
    with monkeypatch.context() as m:
        m.setattr(Path, "write_text", failing_meta_text)
        with pytest.raises(OSError, match="Input/output error") as err:
            run_pipeline(cfg, run_dir, log=lines.append)
    assert "offline_fqi-" in str(err.value) and ".tmp" in str(err.value)
    assert any(line.startswith("[done] offline_mvr_rfqi") for line in lines)
    assert not list((run_dir / "artefacts").glob("offline_fqi-*/meta.json"))

    # 3. the disk is fine again: the dataset is recomputed, the rest skipped, the results identical
    lines.clear()
    run_pipeline(cfg, run_dir, log=lines.append)
    assert any(line.startswith("[run ] offline_fqi") for line in lines)
    assert any(line.startswith("[skip] offline_mvr_rfqi") for line in lines)
    assert (run_dir / "results.csv").read_bytes() == reference


def _only_under(prefix: str, write_text):
    """``write_text`` for files whose directory name starts with ``prefix``; the real one elsewhere."""
    real = Path.write_text

    def wrapped(self, data, *args, **kwargs):
        if self.parent.name.startswith(prefix):
            return write_text(self, data, *args, **kwargs)
        return real(self, data, *args, **kwargs)

    return wrapped


# ---------------------------------------------------------------- a read-only artefact_dir


def _refused_before_any_work(tmp_path: Path, artefact_dir: Path, match: str) -> None:
    cfg = _compose([f"artefact_dir={artefact_dir}"])
    with pytest.raises(ValueError, match=match):
        run_pipeline(cfg, tmp_path / "run", log=lambda msg: pytest.fail(f"work started: {msg}"))
    assert not (tmp_path / "run").exists()


def test_artefact_dir_that_is_a_file_is_refused_before_any_work(tmp_path):
    (tmp_path / "afile").write_text("not a directory")
    _refused_before_any_work(tmp_path, tmp_path / "afile", r"artefact_dir='.*afile' is not a directory")
    _refused_before_any_work(tmp_path, tmp_path / "afile" / "art", r"artefact_dir='.*afile/art' cannot be created")


def test_artefact_dir_without_write_permission_is_refused(tmp_path, monkeypatch):
    """Root ignores permission bits, so ``os.access`` answers as it would for another user."""
    art = tmp_path / "art"
    art.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == art else real(p, mode, **kw))
    _refused_before_any_work(tmp_path, art, "is not writable \\(no write permission\\)")


def test_artefact_dir_on_a_read_only_file_system_is_refused(tmp_path, monkeypatch):
    art = tmp_path / "art"
    art.mkdir()

    def mkstemp(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    _refused_before_any_work(tmp_path, art, "is not writable \\(Read-only file system\\)")


def test_artefact_dir_under_a_read_only_bind_mount_is_refused(tmp_path):
    """A real read-only file system (root included), where this machine lets the test mount one."""
    src, ro = tmp_path / "src", tmp_path / "ro"
    src.mkdir()
    ro.mkdir()
    mounted = subprocess.run(["mount", "--bind", str(src), str(ro)], capture_output=True).returncode == 0
    if not mounted:
        pytest.skip("mount --bind is not permitted here")
    try:
        if subprocess.run(["mount", "-o", "remount,bind,ro", str(ro)], capture_output=True).returncode != 0:
            pytest.skip("a read-only remount is not permitted here")
        with pytest.raises(ValueError, match="is not writable \\(a read-only file system\\)"):
            check_artefact_root(ro)
        with pytest.raises(ValueError, match="cannot be created \\(Read-only file system"):
            check_artefact_root(ro / "art")
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)
    assert list(src.iterdir()) == []


def test_read_only_artefact_dir_through_the_cli_is_one_line(tmp_path):
    (tmp_path / "afile").write_text("x")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run(
        [sys.executable, "-m", "torchrl_dr.run", "experiment=smoke", f"hydra.run.dir={tmp_path / 'run'}",
         f"artefact_dir={tmp_path / 'afile'}"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"config error: artefact_dir='{tmp_path / 'afile'}' is not a directory; expected a writable directory"]
    assert "Traceback" not in proc.stderr + proc.stdout and "[run ]" not in proc.stdout
