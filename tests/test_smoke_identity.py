"""Refactors keep behaviour: the ``experiment=smoke`` run against golden values.

The golden file (``tests/smoke_identity_golden.json``) holds, for one smoke run on a single torch
thread: the artefact directory names (stage + content hash), each stage's key record from
``meta.json``, ``results.csv``'s sha256, and the sha256 of every artefact file whose bytes are
deterministic (``.pt`` checkpoints, memmap datasets, ``method.json``, ...). Timing fields
(``meta.json`` apart from its key, ``planner.json``'s ``fit_seconds``, the ``logs/`` folders) vary
run to run and are left out. Two runs of the same code produce byte-identical files on one machine
and torch build; floating-point results may differ on another CPU or torch version, in which case
the golden file is regenerated there from an unchanged checkout with::

    python tests/test_smoke_identity.py --write
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = Path(__file__).with_name("smoke_identity_golden.json")
VOLATILE_FILES = {"meta.json", "planner.json"}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_smoke(run_dir: Path) -> None:
    """Run ``experiment=smoke`` into ``run_dir`` in a subprocess (one torch thread)."""
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", "PYTHONPATH": path}
    proc = subprocess.run([sys.executable, "-m", "torchrl_dr.run", "experiment=smoke", f"hydra.run.dir={run_dir}"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"smoke run failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")


def fingerprint(run_dir: Path) -> dict:
    """The run's deterministic face: stage directories, key records, results and file hashes."""
    artefacts = run_dir / "artefacts"
    stages = sorted(p.name for p in artefacts.iterdir() if p.is_dir())
    keys, files, planners = {}, {}, {}
    for name in stages:
        stage = artefacts / name
        keys[name] = json.loads((stage / "meta.json").read_text())["key"]
        if (stage / "planner.json").exists():
            record = json.loads((stage / "planner.json").read_text())
            record.pop("fit_seconds")
            planners[name] = record
        for path in sorted(stage.rglob("*")):
            rel = path.relative_to(stage)
            if path.is_file() and rel.parts[0] != "logs" and str(rel) not in VOLATILE_FILES:
                files[f"{name}/{rel.as_posix()}"] = _sha256(path)
    return {"stages": stages, "keys": keys, "planners": planners, "files": files,
            "results_csv": _sha256(run_dir / "results.csv")}


@pytest.fixture(scope="module")
def smoke_fingerprint(tmp_path_factory) -> dict:
    run_dir = tmp_path_factory.mktemp("smoke_identity") / "run"
    run_smoke(run_dir)
    return fingerprint(run_dir)


@pytest.fixture(scope="module")
def golden() -> dict:
    return json.loads(GOLDEN.read_text())


def test_stage_directory_names_are_unchanged(smoke_fingerprint, golden):
    assert smoke_fingerprint["stages"] == golden["stages"]


def test_stage_key_records_are_unchanged(smoke_fingerprint, golden):
    assert smoke_fingerprint["keys"] == golden["keys"]
    assert smoke_fingerprint["planners"] == golden["planners"]


def test_results_csv_is_byte_identical(smoke_fingerprint, golden):
    assert smoke_fingerprint["results_csv"] == golden["results_csv"]


def test_artefact_files_are_byte_identical(smoke_fingerprint, golden):
    assert sorted(smoke_fingerprint["files"]) == sorted(golden["files"])
    changed = [k for k, v in golden["files"].items() if smoke_fingerprint["files"][k] != v]
    assert not changed, f"artefact files whose bytes changed: {changed}"


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_smoke_identity.py --write   (records the golden file from this checkout)")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        run_smoke(Path(tmp) / "run")
        GOLDEN.write_text(json.dumps(fingerprint(Path(tmp) / "run"), indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")
