"""Vectorized hydra sweeps (``-m seed=0,1 vectorize=[seed]``) against the plain multirun.

The same tiny sweep (2 seeds; FQI, RFQI, MVR+FQI, MVR+RFQI) runs twice through ``python -m torchrl_dr.run -m``:
plainly (one job per seed) and with ``vectorize=[seed]`` (one job; FQI, RFQI with its default
``tv_floor=state_sample`` and MVR+FQI stacked; smoke's K-sample KL MVR+RFQI is not stackable: it
falls back to its per-run stage).
Both must write the same files in the same directories, the same CSV rows (methods,
perturbation points, episodes, seeds, query counts), the fallback stage's exact sequential
result, and stacked weights equal to the sequential ones to float rounding.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_dr.checkpointing import load_tensors
from torchrl_dr.config import Config, register_configs, validate
from torchrl_dr.pipeline.runner import as_config, run_group

ROOT = Path(__file__).resolve().parent.parent
register_configs()

TINY = [
    "experiment=smoke", "collector.budget=10", "behavior.sac.true_steps=60", "behavior.sac.model_steps=60",
    "behavior.sac.init_random_steps=30", "behavior.dataset.num_transitions=400", "behavior.dataset.num_envs=40",
    "eval.perturbations.length.values=[0.5]", "eval.plot=false", "eval.episodes=1", "num_threads=1",
]
METHODS = "eval.methods=[FQI,RFQI,MVR+FQI,MVR+RFQI]"
#: stacked vs sequential offline weights (batched matmuls round differently; Adam amplifies it
#: where a gradient is near 0): measured <= 1e-5 after 20 updates
WEIGHT_ATOL = 1e-4
#: returns of the evaluated policies built from those weights: measured <= 1e-7 relative here
RETURN_RTOL = 1e-3


def _sweep(out: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torchrl_dr.run", "-m", *TINY, METHODS, "seed=0,1", f"hydra.sweep.dir={out}", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and "artefacts" not in p.parts}


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _job(root: Path, seed: int) -> Path:
    (job,) = [p for p in root.iterdir() if p.is_dir() and p.name.endswith(f"seed={seed}")]
    return job


def _artefact(job: Path, stage: str) -> Path:
    (path,) = [p for p in (job / "artefacts").iterdir() if p.name.rsplit("-", 1)[0] == stage and "." not in p.name]
    return path


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    root = tmp_path_factory.mktemp("vsweep")
    plain = _sweep(root / "plain")
    assert plain.returncode == 0, plain.stdout[-3000:] + plain.stderr[-3000:]
    vec = _sweep(root / "vec", "vectorize=[seed]")
    assert vec.returncode == 0, vec.stdout[-3000:] + vec.stderr[-3000:]
    return root / "plain", root / "vec", vec.stdout + vec.stderr


@pytest.mark.timeout(600)
def test_vectorized_sweep_writes_the_files_and_rows_of_the_plain_multirun(sweeps) -> None:
    plain, vec, out = sweeps
    assert _files(plain) == _files(vec)  # results.csv, report.md, timings.json, config.yaml, .hydra/, run.log
    assert out.count("2 runs stacked") == 3  # FQI, RFQI (state-sample floor) and MVR+FQI
    assert "offline_mvr_rfqi: not stacked, runs per run as usual: k_samples=4" in out
    for seed in (0, 1):
        a, b = _job(plain, seed), _job(vec, seed)
        assert (a / "config.yaml").read_text() == (b / "config.yaml").read_text()
        rows_a, rows_b = _rows(a / "results.csv"), _rows(b / "results.csv")
        assert list(rows_a[0]) == list(rows_b[0])  # the same columns
        assert len(rows_a) == len(rows_b) and {r["seed"] for r in rows_b} == {str(seed)}
        for ra, rb in zip(rows_a, rows_b):
            assert {k: v for k, v in ra.items() if k != "return"} == {k: v for k, v in rb.items() if k != "return"}
            ret_a, ret_b = float(ra["return"]), float(rb["return"])
            if ra["method"] in ("MVR+RFQI", "zero-action"):  # not stacked: the sequential stage, exactly
                assert ret_a == ret_b, ra
            else:
                assert abs(ret_a - ret_b) <= RETURN_RTOL * abs(ret_a), (ra, rb)
        timings = json.loads((b / "timings.json").read_text())
        assert timings["vectorized_group"] == {"run": seed, "runs": 2}
        assert set(json.loads((a / "timings.json").read_text())) | {"vectorized_group"} == set(timings)


@pytest.mark.timeout(600)
def test_stacked_offline_artefacts_match_the_sequential_ones(sweeps) -> None:
    plain, vec, _ = sweeps
    for seed in (0, 1):
        a, b = _job(plain, seed), _job(vec, seed)
        # the fallback stage is the sequential artefact itself (same content key)
        assert _artefact(a, "offline_mvr_rfqi").name == _artefact(b, "offline_mvr_rfqi").name
        for stage in ("offline_fqi", "offline_rfqi", "offline_mvr_fqi"):
            seq, stacked = _artefact(a, stage), _artefact(b, stage)
            # only equal to float rounding: stored under its own key (marked stacked), same files
            assert seq.name != stacked.name
            meta = json.loads((stacked / "meta.json").read_text())
            assert meta["key"]["stacked"] is True and meta["stacked"]["runs"] == 2
            seq_meta = json.loads((seq / "meta.json").read_text())
            assert {k: v for k, v in meta["key"].items() if k != "stacked"} == seq_meta["key"]
            assert set(meta["files"]) == set(seq_meta["files"])
            assert (seq / "method.json").read_text() == (stacked / "method.json").read_text()
            wa, wb = load_tensors(seq / "loss.pt", "seq"), load_tensors(stacked / "loss.pt", "stacked")
            assert set(wa) == set(wb)
            for key, value in wa.items():
                if isinstance(value, torch.Tensor) and value.is_floating_point():
                    assert (value - wb[key]).abs().max() <= WEIGHT_ATOL, (stage, key)
        # the runs differ (their own seeds), as the sequential runs do
    w0 = load_tensors(_artefact(_job(vec, 0), "offline_fqi") / "loss.pt", "a")
    w1 = load_tensors(_artefact(_job(vec, 1), "offline_fqi") / "loss.pt", "b")
    assert any(not torch.equal(v, w1[k]) for k, v in w0.items() if isinstance(v, torch.Tensor))


@pytest.mark.timeout(600)
def test_rerun_of_a_vectorized_sweep_skips_every_stage(sweeps) -> None:
    _, vec, _ = sweeps
    before = {s: (_job(vec, s) / "results.csv").read_bytes() for s in (0, 1)}
    again = _sweep(vec, "vectorize=[seed]")
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "[run ]" not in again.stdout
    for s in (0, 1):
        assert (_job(vec, s) / "results.csv").read_bytes() == before[s]
        assert all(e["skipped"] for e in json.loads((_job(vec, s) / "timings.json").read_text())["stages"])


def test_invalid_vectorize_entry_fails_before_any_work(tmp_path: Path) -> None:
    cfg = as_config(Config())
    cfg.vectorize = ["algo.fqi.steps"]
    with pytest.raises(ValueError, match=r"'algo.fqi.steps' cannot be vectorized.*allowed keys: \['seed'"):
        validate(cfg)
    cfg.vectorize = ["seed", "seed"]
    with pytest.raises(ValueError, match="more than once"):
        validate(cfg)
    proc = _sweep(tmp_path / "bad", "vectorize=[algo.fqi.steps]")
    assert proc.returncode != 0
    assert "'algo.fqi.steps' cannot be vectorized" in proc.stderr + proc.stdout
    assert not any((tmp_path / "bad").rglob("results.csv"))
    assert not any((tmp_path / "bad").rglob("artefacts"))


def test_radius_group_stacks_rfqi_and_trains_a_shared_fqi_once(tmp_path: Path) -> None:
    """A radius sweep (``vectorize=[algo.rfqi.rho]``) with one artefact_dir: RFQI-TV (batch floor) is
    stacked over rho, FQI (the same in both runs) trained once; the upstream stages are shared."""
    with initialize_config_dir(config_dir=str(ROOT / "torchrl_dr" / "conf"), version_base="1.3"):
        cfgs = [compose(config_name="config", overrides=TINY + [
            "eval.methods=[FQI,RFQI]", "algo.rfqi.tv_floor=batch", f"algo.rfqi.rho={rho}",
            f"artefact_dir={tmp_path / 'shared'}"]) for rho in (0.3, 0.6)]
    lines: list[str] = []
    summaries = run_group(cfgs, [tmp_path / "rho0.3", tmp_path / "rho0.6"], log=lines.append)
    assert "[vectorize] offline_rfqi: 2 runs stacked, 20 updates each" in "\n".join(lines)
    assert "[vectorize] offline_fqi: 1 runs stacked, 20 updates each" in "\n".join(lines)
    fqi = [[e for e in s["stages"] if e["stage"] == "offline_fqi"][0] for s in summaries]
    assert fqi[0]["artefact"] == fqi[1]["artefact"] and [e["skipped"] for e in fqi] == [False, True]
    rfqi = {e["artefact"] for s in summaries for e in s["stages"] if e["stage"] == "offline_rfqi"}
    assert len(rfqi) == 2
    for rho in (0.3, 0.6):
        rows = _rows(tmp_path / f"rho{rho}" / "results.csv")
        assert {r["method"] for r in rows} == {"FQI", "RFQI", "zero-action"}
