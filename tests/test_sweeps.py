"""Concurrent sweeps: four hydra ``-m`` jobs sharing one ``artefact_dir`` compute each shared stage once.

The sweep ``algo.fqi.steps=20,21 x eval.episodes=1,2`` (FQI only, tiny budgets) runs as four
concurrent jobs through the joblib launcher (``hydra/launcher=local``) and through
``hydra/launcher=submitit_local`` (the SLURM code path, run locally). The MVR model, the SAC
behaviour policy on P^o and the simulator dataset are shared by all four jobs and the FQI
policies by two each: the jobs' ``timings.json`` must show every artefact computed exactly once
(``skipped: false`` in one job, ``true`` in the others), and a job's ``results.csv`` must equal
that of the same config run alone.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_dr.config import register_configs
from torchrl_dr.pipeline.runner import run_pipeline

ROOT = Path(__file__).resolve().parent.parent
register_configs()

TINY = [
    "collector.budget=10", "behavior.sac.true_steps=60", "behavior.sac.init_random_steps=30",
    "behavior.dataset.num_transitions=400", "behavior.dataset.num_envs=40", "eval.perturbations.length.values=[0.5]",
    "eval.plot=false", "eval.methods=[FQI]", "num_threads=1",
]
SWEEP = ["algo.fqi.steps=20,21", "eval.episodes=1,2"]
SHARED = {"mvr", "baseline_true", "dataset_simulator"}

pytestmark = pytest.mark.sweep


def _sweep(tmp_path: Path, launcher: list[str]) -> list[Path]:
    arts = tmp_path / "artefacts"
    cmd = [sys.executable, "-m", "torchrl_dr.run", "-m", "experiment=smoke", *TINY, *SWEEP, *launcher,
           f"artefact_dir={arts}", f"hydra.sweep.dir={tmp_path / 'multirun'}", "hydra.sweep.subdir=${hydra.job.num}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    jobs = sorted(p.parent for p in (tmp_path / "multirun").rglob("timings.json"))
    assert len(jobs) == 4, jobs
    return jobs


def _check_each_artefact_computed_once(jobs: list[Path]) -> None:
    computed: Counter[str] = Counter()
    seen: Counter[str] = Counter()
    for job in jobs:
        assert (job / "results.csv").is_file()
        for entry in json.loads((job / "timings.json").read_text())["stages"]:
            seen[entry["artefact"]] += 1
            computed[entry["artefact"]] += not entry["skipped"]
    assert set(seen) == set(computed)
    assert all(n == 1 for n in computed.values()), computed  # 0 stages computed twice
    shared = {a for a in seen if a.rsplit("-", 1)[0] in SHARED}
    assert len(shared) == 3 and all(seen[a] == 4 for a in shared), seen
    fqi = [a for a in seen if a.startswith("offline_fqi-")]
    assert len(fqi) == 2 and all(seen[a] == 2 for a in fqi), seen


def _overrides(job: Path) -> list[str]:
    lines = (job / ".hydra" / "overrides.yaml").read_text().splitlines()
    return [line[2:].strip() for line in lines if line.startswith("- ")]


def _alone(tmp_path: Path, job: Path) -> bytes:
    over = [o for o in _overrides(job) if not o.startswith(("artefact_dir=", "hydra/launcher=", "hydra.launcher."))]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=over)
    run_pipeline(cfg, tmp_path / "alone", log=lambda m: None)
    return (tmp_path / "alone" / "results.csv").read_bytes()


@pytest.mark.timeout(900)
def test_joblib_sweep_shares_stages_and_matches_a_run_alone(tmp_path):
    jobs = _sweep(tmp_path, ["hydra/launcher=local", "hydra.launcher.n_jobs=4"])
    _check_each_artefact_computed_once(jobs)
    job = next(j for j in jobs if {"algo.fqi.steps=21", "eval.episodes=2"} <= set(_overrides(j)))
    assert (job / "results.csv").read_bytes() == _alone(tmp_path, job)


@pytest.mark.timeout(900)
def test_submitit_local_sweep_shares_stages(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    jobs = _sweep(tmp_path, ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=15",
                             "hydra.launcher.cpus_per_task=1"])
    _check_each_artefact_computed_once(jobs)
