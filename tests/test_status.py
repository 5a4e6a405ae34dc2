"""torchrl_dr.pipeline.status: where each stage of a run stands, read from its store without
running, locking or writing anything."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module

from torchrl_dr.config import register_configs
from torchrl_dr.pipeline.runner import list_plans
from torchrl_dr.pipeline.status import STATES, format_status, run_status, stage_status

register_configs()


@pytest.fixture(scope="module")
def smoke_cfg():
    with initialize_config_module(config_module="torchrl_dr.conf", version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=smoke"])


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")) if root.exists() else []


def _lock(root: Path, artefact: str, pid: int, host: str | None = None) -> None:
    (root / f".{artefact}.lock").write_text(json.dumps(
        {"pid": pid, "host": host or socket.gethostname(), "since": "2026-01-01T00:00:00"}))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_fresh_run_is_not_started_and_nothing_is_written(smoke_cfg, tmp_path):
    statuses = run_status(smoke_cfg, tmp_path / "run")
    assert [s.state for s in statuses] == ["not started"] * 11
    assert not (tmp_path / "run").exists()
    by_name = {s.name: s for s in statuses}
    assert by_name["behavior_model"].unit == "steps" and by_name["behavior_model"].total == smoke_cfg.behavior.sac.model_steps
    assert by_name["baseline_true"].total == smoke_cfg.behavior.sac.true_steps
    assert by_name["mvr_rfqi"].unit == "updates" and by_name["mvr_rfqi"].total == smoke_cfg.algo.mvr_rfqi.steps
    assert by_name["mvr"].total is None and by_name["mvr_rfvi"].total is None  # they log no steps


def test_started_stages_are_running_or_stopped_with_their_logged_step(smoke_cfg, tmp_path):
    run_dir = tmp_path / "run"
    root = run_dir / "artefacts"
    plans = {p.name: p for p in list_plans(smoke_cfg, run_dir)}
    names = {n: stage_status(root, p).artefact for n, p in plans.items()}
    dataset = next(n for n in names if n.startswith("dataset_model@"))
    # mvr finished; behavior_model running (its lock held by this live process); baseline_true killed
    (root / names["mvr"]).mkdir(parents=True)
    (root / names["mvr"] / "meta.json").write_text(json.dumps({"wall_s": 12.5, "attempts": 2}))
    for name, pid, step in (("behavior_model", os.getpid(), 250), ("baseline_true", _dead_pid(), 140)):
        work = root / f"{names[name]}.work"
        (work / "logs" / "train" / "scalars").mkdir(parents=True)
        (work / "logs" / "train" / "scalars" / "recent_return.csv").write_text(f"50,-3.0\n{step - 50},-2.0\n{step},-1.0\n")
        (work / "logs" / "train" / "scalars" / "alpha.csv").write_text("50,0.1\n")
        (work / "sac_checkpoint.pt").write_bytes(b"x")
        for i, wall in enumerate((100.0, 20.0)):
            (work / f".attempt-{i}-{i}.json").write_text(json.dumps({"pid": i, "wall_s": wall, "cpu_s": 1.0,
                                                                    "peak_rss_mb": 1.0}))
        _lock(root, names[name], pid)
    (root / f"{names['baseline_true']}.work" / ".attempt-9-9.json").write_text("{damaged")
    (root / f"{names[dataset]}.work").mkdir()  # started, no record yet, no lock
    before = _files(root)
    statuses = {s.name: s for s in run_status(smoke_cfg, run_dir)}
    assert _files(root) == before, "reading the status wrote something"
    done, running, killed = statuses["mvr"], statuses["behavior_model"], statuses["baseline_true"]
    assert (done.state, done.spent_s, done.attempts) == ("done", 12.5, 2)
    assert (running.state, running.step, running.spent_s, running.attempts) == ("running", 250, 120.0, 2)
    assert running.holder.startswith(f"pid {os.getpid()} on host") and running.checkpoint_at is not None
    assert (killed.state, killed.step, killed.holder) == ("stopped", 140, None)
    assert (killed.spent_s, killed.attempts, killed.unreadable_records) == (120.0, 2, 1)  # left out, and said
    assert running.unreadable_records == 0
    assert statuses[dataset].state == "stopped" and statuses[dataset].step is None
    assert statuses["mvr_rfqi"].state == "not started"
    assert {s.state for s in statuses.values()} == set(STATES) - {"damaged"}
    (root / names["mvr"] / "meta.json").write_text("{cut sh")
    assert stage_status(root, plans["mvr"]).state == "damaged"
    (root / names["mvr"] / "meta.json").write_text(json.dumps({"wall_s": 12.5, "attempts": 2}))
    table = format_status(list(statuses.values())).splitlines()
    assert table[0].split() == ["stage", "artefact", "state", "progress", "spent"]
    row = next(line for line in table if line.startswith("behavior_model "))
    assert f"250 / {running.total:,} steps" in row and "over 2 attempts" in row and "running" in row
    assert killed.left_s is None and done.left_s is None and statuses["mvr_rfqi"].left_s is None
    assert len(table) == 12 and all(line == line.rstrip() for line in table)
    row = next(line for line in table if line.startswith("baseline_true "))
    assert "≥ 120 s over 2 attempts (1 unreadable cost record(s) left out)" in row


def test_a_lock_held_on_another_host_is_taken_at_its_word(smoke_cfg, tmp_path):
    run_dir = tmp_path / "run"
    root = run_dir / "artefacts"
    plan = list_plans(smoke_cfg, run_dir)[0]
    artefact = stage_status(root, plan).artefact
    (root / f"{artefact}.work").mkdir(parents=True)
    _lock(root, artefact, _dead_pid(), host="elsewhere-" + socket.gethostname())
    status = stage_status(root, plan)
    assert status.state == "running" and "elsewhere-" in status.holder
    (root / f".{artefact}.lock").write_text("{not json")  # being written: nobody is known to hold it
    assert stage_status(root, plan).state == "stopped"


def test_the_status_view_and_the_store_name_the_same_paths(tmp_path):
    """One rule spells an artefact's directories: the store writes where the status view reads."""
    from torchrl_dr.pipeline.artefacts import ArtefactStore, artefact_paths
    from torchrl_dr.pipeline.stages.plan import StagePlan

    key = {"what": "a stage that stops once", "n": 2}
    store = ArtefactStore(tmp_path / "store", log=lambda m: None)
    seen = {}

    def stop_once(out, work):
        seen["work"] = work
        raise KeyboardInterrupt  # an attempt that ends before it finishes keeps its work directory

    with pytest.raises(KeyboardInterrupt):
        store.run("offline_fqi", key, stop_once)
    paths = artefact_paths(store.root, "offline_fqi", key)
    assert seen["work"] == paths.work and paths.work.is_dir() and store.path_for("offline_fqi", key) == paths.final
    plan = StagePlan(stage="offline_fqi", key=key, upstream={}, run=stop_once, name="fqi")
    status = stage_status(store.root, plan)
    assert status.artefact == paths.name and status.state == "stopped" and status.attempts == 1
    art = store.run("offline_fqi", key, lambda out, work: {"queries": 0})
    assert (art.path, art.key_hash, paths.name) == (paths.final, paths.key_hash, f"offline_fqi-{paths.key_hash}")
    assert stage_status(store.root, plan).state == "done" and (paths.final / "meta.json").is_file()
    with pytest.raises(ValueError, match="stage name must be alphanumeric"):
        artefact_paths(store.root, "../escape", key)


def test_a_started_stage_says_how_long_it_has_left_at_its_mean_rate():
    """spent / step per step, over what the budget has left; no estimate from a partial cost."""
    from torchrl_dr.pipeline.status import StageStatus

    half = StageStatus("baseline_true", "baseline_true-0123456789ab", "stopped", 250_000, 1_000_000, "steps",
                       7200.0, 3, "2026-01-01 00:00:00")
    assert half.left_s == pytest.approx(21_600.0)
    assert "2.00 h over 3 attempts, about 6.00 h left at the mean rate so far" in format_status([half])
    assert StageStatus(**{**half.__dict__, "state": "running"}).left_s == pytest.approx(21_600.0)
    for other in ({"unreadable_records": 1}, {"step": None}, {"step": 0}, {"spent_s": 0.0}, {"total": None},
                  {"state": "done"}, {"state": "not started"}):
        assert StageStatus(**{**half.__dict__, **other}).left_s is None, other
    assert StageStatus(**{**half.__dict__, "step": 1_000_050}).left_s == 0.0  # logged past its budget
