"""The chaos sweep benchmark at 4 jobs and 2 kills: its JSON parsed and checked.

Two plain jobs (one seed x two radii) and a stacked group of two seeds share one artefact
directory; the joblib launcher is SIGKILLed once and one of its job processes once, at random
moments (within 1.5 s of one of its first stages starting), and the sweep is relaunched until it completes. Every job's ``results.csv`` must then be
there and byte-equal to a clean sequential run's, no finished stage may have been computed again,
and no lock file may be left.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.sweep


@pytest.mark.timeout(1500)
def test_chaos_sweep_completes_identically_after_kills_of_a_job_and_of_the_launcher(tmp_path):
    cmd = [sys.executable, str(ROOT / "benchmarks" / "chaos_sweep.py"), "--seeds", "0", "--radii", "0.3,0.6",
           "--stacked-seeds", "1,2", "--kills", "2", "--seed", "3", "--max-delay-s", "1.5", "--workdir", str(tmp_path / "chaos")]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1450)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["jobs"] == 4
    assert report["kills"] == 2 and report["kills_of_launcher"] == 1 and report["kills_of_jobs"] == 1, report
    assert report["relaunches"] >= 2  # each kill ends its launch
    assert report["kills_inside_a_stage"] >= 1, report["launches"]
    assert report["complete"] and report["identical_to_clean"], report
    assert report["stages_computed_twice"] == 0 and report["stage_starts"] > 0
    assert report["stale_locks_left"] == 0
    jobs = [p for sweep in ("plain", "stacked") for p in (tmp_path / "chaos" / "chaos" / sweep).glob("*/results.csv")]
    assert len(jobs) == 4
