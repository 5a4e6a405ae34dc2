"""One SIGKILL and one corruption on a tiny smoke pipeline (the full study: benchmarks/fault_injection.py).

The pipeline (hydra CLI, in a subprocess) is killed with SIGKILL inside the SAC stage once it has
written a resumable checkpoint; the resumed run must produce the ``results.csv`` of an
uninterrupted run byte for byte. Then a memmap file of a finished dataset artefact is altered:
the next run must report it, recompute it, and again reproduce the same ``results.csv``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_dr.config import register_configs
from torchrl_dr.pipeline.runner import run_pipeline

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("fault_injection", ROOT / "benchmarks" / "fault_injection.py")
fi = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fi)
register_configs()

#: one torch thread in the subprocess and in-process runs alike, so their floats agree bitwise
EXTRA = [*fi.CHECKPOINTS, *fi.TINY, "num_threads=1", "algo.log_every=5"]  # log_every: offline fits log rows


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=smoke", *overrides])


def _stage_logs(run_dir: Path, stage: str) -> dict[str, str]:
    """A stage artefact's CSV logs; of a timing (``updates_per_second``) only its steps."""
    art = next(p for p in (run_dir / "artefacts").glob(f"{stage}-*") if p.name.count(".") == 0)
    logs = {}
    for p in sorted((art / "logs").rglob("*.csv")):
        text = p.read_text()
        if p.stem == "updates_per_second":
            text = "".join(line.split(",")[0] + "\n" for line in text.splitlines())
        logs[str(p.relative_to(art))] = text
    return logs


@pytest.mark.timeout(600)
def test_killed_run_resumes_identically_and_a_corrupted_artefact_is_recomputed(tmp_path):
    cfg = _compose(EXTRA)
    run_pipeline(cfg, tmp_path / "ref", log=lambda m: None)
    reference = (tmp_path / "ref" / "results.csv").read_bytes()

    run_dir = tmp_path / "run"
    checkpoint = str(run_dir / "artefacts" / "behavior_model-*.work" / "sac_checkpoint.pt")
    kill = fi.run_and_kill(fi.command(run_dir, None, EXTRA), "behavior_model", "inside", 0.0, {}, wait_for=checkpoint)
    assert kill["killed"] and kill["rc"] == -9, kill
    assert kill["in_stage"] == "behavior_model"
    assert not (run_dir / "results.csv").exists()

    lines: list[str] = []
    run_pipeline(cfg, run_dir, log=lines.append)  # resume: finished stages skipped, SAC from its checkpoint
    assert any(line.startswith("[skip] mvr") for line in lines)
    assert (run_dir / "results.csv").read_bytes() == reference
    # the SAC stage's cost counts both attempts: the killed one left its record
    behavior = next(p for p in (run_dir / "artefacts").glob("behavior_model-*") if p.name.count(".") == 0)
    meta = json.loads((behavior / "meta.json").read_text())
    assert meta["attempts"] == 2 and "uncounted_attempts" not in meta
    assert meta["wall_s"] > meta["attempt_wall_s"] and meta["cpu_s"] >= meta["attempt_cpu_s"]
    # and its CSV logs are those of the uninterrupted run, row for row (not only the last attempt's)
    assert _stage_logs(run_dir, "behavior_model") == _stage_logs(tmp_path / "ref", "behavior_model") != {}

    # the same for an offline fit killed after one of its checkpoints
    run2 = tmp_path / "run2"
    offline = str(run2 / "artefacts" / "offline_mvr_rfqi-*.work" / "checkpoint.pt")
    kill = fi.run_and_kill(fi.command(run2, None, EXTRA), "offline_mvr_rfqi", "inside", 0.0, {}, wait_for=offline)
    assert kill["killed"] and kill["in_stage"] == "offline_mvr_rfqi", kill
    run_pipeline(cfg, run2, log=lambda m: None)
    assert (run2 / "results.csv").read_bytes() == reference
    assert _stage_logs(run2, "offline_mvr_rfqi") == _stage_logs(tmp_path / "ref", "offline_mvr_rfqi") != {}

    dataset = next(p for p in (run_dir / "artefacts").glob("dataset_model-*") if p.name.count(".") == 0)
    fi._flip(max(dataset.glob("storage/**/*.memmap"), key=lambda p: p.stat().st_size))
    lines.clear()
    run_pipeline(cfg, run_dir, log=lines.append)
    assert [line.split()[1] for line in lines if line.startswith("[corrupt]")] == ["dataset_model"]
    assert any(line.startswith("[run ] dataset_model") for line in lines)
    assert (run_dir / "results.csv").read_bytes() == reference
