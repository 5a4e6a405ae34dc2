"""The cost of a stage resumed after a kill: summed over its attempts, or marked a lower bound.

A stage's process is killed with SIGKILL (as at the end of a machine's lease) after its attempt
has recorded some of its cost; the stage resumed in another process must report the cost of both
attempts. An earlier attempt that left no record (an older version) makes the cost a lower bound,
in the artefact's meta, in the run's timings and in the cost table; ``merge.py`` marks such a
stage of an older run from its store's stage log, or takes an archived uninterrupted computation
of the same artefact.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from torchrl_dr.pipeline.artefacts import (ATTEMPT_PREFIX, STAGE_LOG, ArtefactStore, attempts_of_last_computation,
                                           config_hash, logged_attempts)
from torchrl_dr.pipeline.costs import method_costs
from torchrl_dr.pipeline.timing import StageTimer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))
import merge  # noqa: E402

KEY = {"what": "a stage that spins", "n": 1}

_CHILD = textwrap.dedent("""
    import sys, time
    from torchrl_dr.pipeline.artefacts import ArtefactStore
    store = ArtefactStore(sys.argv[1], log=lambda m: None, heartbeat_every=0.05)
    def spin(out, work):
        t = time.perf_counter()
        while time.perf_counter() - t < 120:  # CPU work until killed
            sum(i * i for i in range(10000))
    store.run("planner_mvr_fvi", {"what": "a stage that spins", "n": 1}, spin)
""")


def _record(work: Path) -> dict | None:
    for path in work.glob(f"{ATTEMPT_PREFIX}*.json"):
        try:
            return json.loads(path.read_text())
        except ValueError:  # being replaced right now
            return None
    return None


def _write(out: Path, work: Path) -> dict:
    (out / "value.txt").write_text("done")
    return {"queries": 0}


@pytest.mark.timeout(120)
def test_a_killed_attempts_cost_is_added_to_the_resumed_stage(tmp_path):
    root = tmp_path / "store"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(root)], cwd=ROOT,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
    work = root / f"planner_mvr_fvi-{config_hash(KEY)}.work"
    deadline, killed_at = time.monotonic() + 90, None
    try:
        while time.monotonic() < deadline:
            rec = _record(work) if work.exists() else None
            if rec is not None and rec["wall_s"] >= 0.5 and rec["cpu_s"] >= 0.2:
                killed_at = rec
                break
            time.sleep(0.05)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    assert killed_at is not None, "the child never recorded half a second of its attempt"
    left = _record(work)  # the last record before the kill: at least what was seen
    assert left["wall_s"] >= killed_at["wall_s"] and left["pid"] == child.pid
    assert logged_attempts(root, work.name[: -len(".work")]) == 1

    lines: list[str] = []
    store = ArtefactStore(root, timing_log=tmp_path / "timings.json", log=lines.append, heartbeat_every=0.05)
    art = store.run("planner_mvr_fvi", KEY, _write)
    meta = art.meta
    assert meta["attempts"] == 2 and "uncounted_attempts" not in meta
    assert meta["wall_s"] == pytest.approx(left["wall_s"] + meta["attempt_wall_s"])
    assert meta["cpu_s"] == pytest.approx(left["cpu_s"] + meta["attempt_cpu_s"])
    assert meta["cpu_s"] >= killed_at["cpu_s"] > meta["attempt_cpu_s"]
    assert any(line.startswith("[run ] planner_mvr_fvi") and line.endswith("attempt 2") for line in lines)
    assert any(line.startswith("[done] planner_mvr_fvi") and "over 2 attempts" in line for line in lines)
    assert not work.exists(), "the records go with the work directory once the stage is finished"
    entry = json.loads((tmp_path / "timings.json").read_text())["stages"][0]
    assert entry["attempts"] == 2 and entry["cpu_s"] == meta["cpu_s"]
    assert attempts_of_last_computation(root, art.path.name) == 2

    # a later run that finds it finished reports the same summed cost
    again = ArtefactStore(root, timing_log=tmp_path / "again.json", log=lambda m: None).run("planner_mvr_fvi", KEY, _write)
    assert again.skipped and again.meta["cpu_s"] == meta["cpu_s"]


def _an_earlier_attempt(tmp_path: Path) -> tuple[Path, Path]:
    """A store where an attempt at the stage started (its 'run' line, its work directory) and died
    without a cost record, as an older version leaves it; returns the root and the work directory."""
    root = tmp_path / "store"
    root.mkdir()
    name = f"planner_mvr_fvi-{config_hash(KEY)}"
    (root / STAGE_LOG).write_text(json.dumps({"event": "run", "artefact": name, "pid": 1, "host": "h", "time": 0}) + "\n")
    (root / f"{name}.work").mkdir()
    return root, root / f"{name}.work"


def test_an_attempt_without_a_cost_record_makes_the_cost_a_lower_bound(tmp_path):
    root, _ = _an_earlier_attempt(tmp_path)
    lines: list[str] = []
    store = ArtefactStore(root, timing_log=tmp_path / "timings.json", log=lines.append)
    meta = store.run("planner_mvr_fvi", KEY, _write).meta
    assert meta["attempts"] == 1 and meta["uncounted_attempts"] == 1 and "attempt_wall_s" not in meta
    assert any("left no cost record: a lower bound" in line for line in lines)
    stages = json.loads((tmp_path / "timings.json").read_text())["stages"]
    assert stages[0]["uncounted_attempts"] == 1
    costs = method_costs(stages, [{"method": "MVR+FVI", "queries": "60"}])
    assert costs["MVR+FVI"]["lower_bound"]
    # one attempt, recorded: no bound
    fresh = ArtefactStore(tmp_path / "other", timing_log=tmp_path / "t2.json", log=lambda m: None)
    fresh.run("planner_mvr_fvi", KEY, _write)
    stages = json.loads((tmp_path / "t2.json").read_text())["stages"]
    assert stages[0]["attempts"] == 1 and not method_costs(stages, [{"method": "MVR+FVI", "queries": "60"}])[
        "MVR+FVI"]["lower_bound"]


def test_an_unreadable_cost_record_is_reported_and_counted_as_unknown(tmp_path):
    root, work = _an_earlier_attempt(tmp_path)
    (work / f"{ATTEMPT_PREFIX}1-0.json").write_text("{not json")
    lines: list[str] = []
    meta = ArtefactStore(root, log=lines.append).run("planner_mvr_fvi", KEY, _write).meta
    assert meta["uncounted_attempts"] == 1
    assert any(line.startswith("[warn] planner_mvr_fvi") and "unreadable" in line for line in lines)


def test_the_timer_reports_its_cost_while_it_runs_and_keeps_a_failing_heartbeat_out_of_the_block():
    beats: list[tuple[float, float, float]] = []
    with StageTimer(interval=0.01, heartbeat=lambda *a: beats.append(a), heartbeat_every=0.02) as timer:
        t = time.perf_counter()
        while time.perf_counter() - t < 0.2:
            pass
    assert beats[0][0] < 0.05 and len(beats) >= 3 and beats[-1][0] <= timer.wall_s + 0.1
    assert all(b[0] <= a[0] for b, a in zip(beats, beats[1:]))

    def fail(*_):
        raise OSError(28, "No space left on device")

    with StageTimer(heartbeat=fail, heartbeat_every=0.01) as timer:
        time.sleep(0.05)
    assert isinstance(timer.heartbeat_error, OSError) and timer.wall_s > 0
    with pytest.raises(ValueError, match="heartbeat_every must be > 0 seconds, got 0"):
        StageTimer(heartbeat_every=0)
    with pytest.raises(ValueError, match="heartbeat_every must be > 0 seconds, got -1"):
        ArtefactStore(Path("unused-never-created"), heartbeat_every=-1)


def _old_run(tmp_path: Path, attempts: int) -> tuple[Path, str]:
    """A run directory as an older version wrote it: no ``attempts`` in its entry; the stage log
    shows ``attempts`` starts of the artefact before it finished."""
    store = tmp_path / "store"
    store.mkdir()
    name = f"planner_mvr_fvi-{config_hash(KEY)}"
    log = [{"event": "run", "artefact": name}] * attempts + [{"event": "done", "artefact": name}]
    (store / STAGE_LOG).write_text("".join(json.dumps(e) + "\n" for e in log))
    run = tmp_path / "outputs" / "preset" / "seed_0"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(f"artefact_dir: {store}\n")
    (run / "timings.json").write_text(json.dumps({"stages": [
        {"stage": "planner_mvr_fvi", "artefact": name, "skipped": False, "wall_s": 10.0, "cpu_s": 9.0,
         "peak_rss_mb": 100.0, "queries": 0}], "total_wall_s": 10.0}, indent=2, sort_keys=True))
    return run, name


def test_merge_marks_a_stage_an_older_version_resumed_or_takes_an_uninterrupted_computation(tmp_path):
    run, name = _old_run(tmp_path, attempts=2)
    marked = json.loads(merge.costed_timings(run, {}))["stages"][0]
    assert marked["uncounted_attempts"] == 1 and marked["cpu_s"] == 9.0
    assert method_costs([marked], [{"method": "MVR+FVI", "queries": "60"}])["MVR+FVI"]["lower_bound"]

    earlier = {"stage": "planner_mvr_fvi", "artefact": name, "skipped": False, "wall_s": 600.0, "cpu_s": 590.0,
               "peak_rss_mb": 120.0}
    complete = merge.complete_computations({"env/seed_0/preset/timings.json": json.dumps({"stages": [earlier]}).encode()})
    taken = json.loads(merge.costed_timings(run, complete))["stages"][0]
    assert (taken["wall_s"], taken["cpu_s"], taken["peak_rss_mb"]) == (600.0, 590.0, 120.0)
    assert taken["resumed"] == {"wall_s": 10.0, "cpu_s": 9.0, "peak_rss_mb": 100.0, "attempts": 2}
    assert "cost_from" in taken and "uncounted_attempts" not in taken
    # merging again (the archive now holds the carried entry) gives the same bytes
    again = merge.complete_computations({"env/seed_0/preset/timings.json": merge.costed_timings(run, complete)})
    assert merge.costed_timings(run, again) == merge.costed_timings(run, complete)
    # a lower-bound entry is never taken as a complete computation
    assert merge.complete_computations({"t/timings.json": json.dumps({"stages": [marked]}).encode()}) == {}


def test_merge_leaves_a_stage_computed_in_one_attempt_as_it_was(tmp_path):
    run, _ = _old_run(tmp_path, attempts=1)
    assert json.loads(merge.costed_timings(run, {})) == json.loads((run / "timings.json").read_text())
