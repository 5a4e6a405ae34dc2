"""Corruption detection: artefacts and checkpoints record sizes + sha256; damage is never silently reused.

An artefact whose file is truncated, altered, deleted or joined by an unrecorded file, or whose
meta.json is unreadable or altered, is reported and recomputed; a checkpoint that no longer
matches its ``.sha256`` record is refused with an error naming the file. A kill at any point of
``save_atomic`` leaves a checkpoint that its record accepts.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from torchrl_dr import checkpointing
from torchrl_dr.checkpointing import load_tensors, save_atomic
from torchrl_dr.pipeline.artefacts import LEGACY, ArtefactStore, verify_artefact


class Stage:
    """A stage writing a torch file, a raw binary (as a memmap dataset) and a nested log; counts its runs."""

    def __init__(self) -> None:
        self.runs = 0

    def __call__(self, out: Path, work: Path) -> dict:
        self.runs += 1
        save_atomic({"w": torch.arange(64.0)}, out / "model.pt")
        (out / "storage").mkdir()
        torch.arange(1000, dtype=torch.float32).numpy().tofile(out / "storage" / "observation.memmap")
        (out / "logs").mkdir()
        (out / "logs" / "train.csv").write_text("1,0.5\n2,0.25\n")
        return {"queries": 7}


def _flip(path: Path, pos: int) -> None:
    data = bytearray(path.read_bytes())
    data[pos % len(data)] ^= 0x01
    path.write_bytes(bytes(data))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


CORRUPTIONS = {
    "truncate memmap": lambda d: _truncate(d / "storage" / "observation.memmap"),
    "flip a byte of the memmap": lambda d: _flip(d / "storage" / "observation.memmap", 1234),
    "flip a byte of model.pt": lambda d: _flip(d / "model.pt", 700),
    "truncate model.pt": lambda d: _truncate(d / "model.pt"),
    "delete the log": lambda d: (d / "logs" / "train.csv").unlink(),
    "plant an extra file": lambda d: (d / "storage" / "extra.memmap").write_bytes(b"\0" * 8),
    "truncate meta.json": lambda d: _truncate(d / "meta.json"),
    "alter a value in meta.json": lambda d: (d / "meta.json").write_text(
        (d / "meta.json").read_text().replace('"queries": 7', '"queries": 0')),
    "alter a file record in meta.json": lambda d: (d / "meta.json").write_text(
        json.dumps({**json.loads((d / "meta.json").read_text()), "files": {}})),
}


def test_intact_artefact_is_verified_and_reused(tmp_path):
    store, stage = ArtefactStore(tmp_path, log=lambda m: None), Stage()
    first = store.run("mvr", {"a": 1}, stage)
    assert set(first.meta["files"]) == {"model.pt", "model.pt.sha256", "storage/observation.memmap", "logs/train.csv"}
    assert verify_artefact(first.path)[1] is None
    again = store.run("mvr", {"a": 1}, stage)
    assert again.skipped and stage.runs == 1 and store.corruptions == []


@pytest.mark.parametrize("how", sorted(CORRUPTIONS))
def test_damaged_artefact_is_detected_and_recomputed(tmp_path, how):
    lines: list[str] = []
    store, stage = ArtefactStore(tmp_path, log=lines.append), Stage()
    art = store.run("dataset", {"a": 1}, stage)
    before = {p: (art.path / p).read_bytes() for p in art.meta["files"]}
    CORRUPTIONS[how](art.path)
    assert verify_artefact(art.path)[1] is not None
    again = store.run("dataset", {"a": 1}, stage)
    assert not again.skipped and stage.runs == 2
    assert [c["artefact"] for c in store.corruptions] == [art.path.name]
    assert any(line.startswith("[corrupt] dataset") for line in lines)
    assert (tmp_path / f"{art.path.name}.corrupt").is_dir()  # kept aside for inspection
    # the recomputed artefact is intact and equal to the original
    assert verify_artefact(again.path)[1] is None
    assert {p: (again.path / p).read_bytes() for p in again.meta["files"]} == before
    assert again.meta["queries"] == 7


def test_artefact_of_an_older_version_is_reused_with_a_warning_and_then_protected(tmp_path):
    lines: list[str] = []
    store, stage = ArtefactStore(tmp_path, log=lines.append), Stage()
    art = store.run("mvr", {"a": 1}, stage)
    meta = json.loads((art.path / "meta.json").read_text())
    del meta["files"], meta["meta_sha256"]
    (art.path / "meta.json").write_text(json.dumps(meta))
    assert verify_artefact(art.path)[1] == LEGACY
    again = store.run("mvr", {"a": 1}, stage)
    assert again.skipped and stage.runs == 1
    assert any(line.startswith("[warn] mvr") for line in lines)
    assert verify_artefact(art.path)[1] is None  # records written now
    _flip(art.path / "model.pt", 300)
    assert not store.run("mvr", {"a": 1}, stage).skipped and stage.runs == 2


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_damaged_checkpoint_is_refused_naming_the_file(tmp_path, damage):
    ck = save_atomic({"w": torch.arange(10_000.0), "step": 3}, tmp_path / "work" / "checkpoint.pt")
    _truncate(ck) if damage == "truncate" else _flip(ck, ck.stat().st_size // 2)
    how = "truncated" if damage == "truncate" else "altered"
    with pytest.raises(ValueError, match=rf"trainer checkpoint .*checkpoint.pt is corrupt \({how}\)"):
        checkpointing.load_checkpoint_dict(ck, ["w"], "trainer checkpoint")


def test_a_flipped_byte_would_load_silently_without_the_record(tmp_path):
    """Why the record exists: torch.load does not check zip CRCs, so the damage goes unnoticed."""
    ck = save_atomic({"w": torch.arange(10_000.0)}, tmp_path / "ck.pt")
    _flip(ck, ck.stat().st_size // 2)
    assert not torch.equal(torch.load(ck, weights_only=True)["w"], torch.arange(10_000.0))


@pytest.mark.parametrize("kill_at", [1, 2, 3])
def test_kill_at_any_step_of_save_atomic_leaves_a_loadable_checkpoint(tmp_path, monkeypatch, kill_at):
    """save_atomic does three renames (record with old+new, file, record with new): die before each."""
    path = tmp_path / "ck.pt"
    save_atomic({"v": torch.tensor(1)}, path)
    real_replace = os.replace
    calls = {"n": 0}

    class Killed(Exception):
        pass

    def dying_replace(src, dst):
        calls["n"] += 1
        if calls["n"] == kill_at:
            raise Killed
        real_replace(src, dst)

    monkeypatch.setattr(checkpointing.os, "replace", dying_replace)
    with pytest.raises(Killed):
        save_atomic({"v": torch.tensor(2)}, path)
    monkeypatch.setattr(checkpointing.os, "replace", real_replace)
    assert int(load_tensors(path)["v"]) in (1, 2)
    save_atomic({"v": torch.tensor(3)}, path)  # and the next save works
    assert int(load_tensors(path)["v"]) == 3
