"""Stacked hydra sweeps (``-m seed=0,1 stack=[seed]``) against the plain multirun.

The same tiny sweep (2 seeds; FQI, RFQI, MVR+FQI, MVR+RFQI, MVR+FVI by the actor-critic route) runs twice through ``python -m torchrl_dr.run -m``:
plainly (one job per seed) and with ``stack=[seed] stack_stages=[sac,offline,planner]`` (one job; both SAC stages stacked
(``train_sac_stacked``); FQI, RFQI with its default ``tv_floor=state_sample`` and MVR+FQI stacked;
smoke's K-sample KL MVR+RFQI is not stackable: it falls back to its per-run stage; MVR+FVI's
actor-critic stacked by ``fit_planners_stacked``).
Both must write the same files in the same directories, the same CSV rows (methods,
perturbation points, episodes, seeds, query counts) and the same zero-action returns.

Every method now trains on data of a stacked SAC policy. A stacked SAC run draws its sequential
run's random numbers but is that run only in distribution in general (tests/test_sac_stacked.py
compares batches of runs); at this sweep's tiny budget (100 updates) it still tracks it to float
rounding (actor weights measured <= 3e-7 apart), so the weights and returns downstream are
compared with tolerances, not exactly.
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
from torchrl_dr.pipeline.timing import GROUP_FIELD

ROOT = Path(__file__).resolve().parent.parent
register_configs()

TINY = [
    "experiment=smoke", "collector.budget=10", "behavior.sac.true_steps=60", "behavior.sac.model_steps=60",
    "behavior.sac.init_random_steps=30", "behavior.dataset.num_transitions=400", "behavior.dataset.num_envs=40",
    "eval.perturbations.length.values=[0.5]", "eval.plot=false", "eval.episodes=1", "num_threads=1",
    # MVR+FVI by the actor-critic route, tiny: stacked by fit_planners_stacked
    "algo.mvr_fvi.route=actor_critic", "algo.mvr_fvi.price_episodes=2", "algo.mvr_fvi.actor_critic.updates=24",
    "algo.mvr_fvi.actor_critic.num_envs=4", "algo.mvr_fvi.actor_critic.updates_per_round=2",
    "algo.mvr_fvi.actor_critic.batch_size=16", "algo.mvr_fvi.actor_critic.init_random_transitions=16",
    "algo.mvr_fvi.actor_critic.log_every=8", "algo.mvr_fvi.actor_critic.hidden=[16,16]",
    "algo.mvr_fvi.actor_critic.checkpoint_every=8",
]
METHODS = "eval.methods=[FQI,RFQI,MVR+FQI,MVR+RFQI,MVR+FVI]"
#: every stage kind stacked (the default leaves the offline stages per run)
ALL_STAGES = "stack_stages=[sac,offline,planner]"
#: stacked vs sequential SAC actors after 100 updates (StackedSAC vs SACLoss, same random numbers):
#: measured <= 3e-7
SAC_ATOL = 1e-5
#: stacked vs sequential weights of the planner (batched matmuls round differently): measured ~1e-8
WEIGHT_ATOL = 1e-4
#: stacked vs sequential offline weights, as a share of the largest weight difference between the two
#: seeds' sequential runs. Batched matmuls round differently, the datasets come from those SAC
#: policies, and Adam amplifies it where a gradient is near 0, so the absolute gap depends on the host:
#: <= 1.4e-5 after 20 updates on one machine, up to 6.1e-3 on another, where two seeds' weights
#: differ by O(0.1-1). A run that followed another seed's stream would sit at a share near 1.
OFFLINE_SHARE = 0.05
#: returns of the evaluated policies built from those weights: measured <= 2e-5 relative here
RETURN_RTOL = 1e-3


def _sweep(out: Path, *extra: str) -> subprocess.CompletedProcess:
    # job directories named by the seed only (the overrides above would make too long a name)
    cmd = [sys.executable, "-m", "torchrl_dr.run", "-m", *TINY, METHODS, "seed=0,1", f"hydra.sweep.dir={out}",
           "hydra.sweep.subdir=job_s${seed}", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and "artefacts" not in p.parts}


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _job(root: Path, seed: int) -> Path:
    (job,) = [p for p in root.iterdir() if p.is_dir() and p.name == f"job_s{seed}"]
    return job


def _artefact(job: Path, stage: str) -> Path:
    (path,) = [p for p in (job / "artefacts").iterdir() if p.name.rsplit("-", 1)[0] == stage and "." not in p.name]
    return path


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    root = tmp_path_factory.mktemp("vsweep")
    plain = _sweep(root / "plain")
    assert plain.returncode == 0, plain.stdout[-3000:] + plain.stderr[-3000:]
    vec = _sweep(root / "vec", "stack=[seed]", ALL_STAGES)
    assert vec.returncode == 0, vec.stdout[-3000:] + vec.stderr[-3000:]
    return root / "plain", root / "vec", vec.stdout + vec.stderr


@pytest.mark.timeout(600)
def test_stacked_sweep_writes_the_files_and_rows_of_the_plain_multirun(sweeps) -> None:
    plain, vec, out = sweeps
    assert _files(plain) == _files(vec)  # results.csv, report.md, timings.json, config.yaml, .hydra/, run.log
    # both SAC stages; FQI, RFQI (state-sample floor) and MVR+FQI; MVR+FVI's actor-critic
    assert out.count("2 runs stacked") == 6
    assert "[stack] planner_mvr_fvi: 2 runs stacked (actor-critic), 24 updates each" in out
    assert "[stack] behavior_model: 2 runs stacked (SAC), 100 updates each" in out
    assert "[stack] baseline_true: 2 runs stacked (SAC), 100 updates each" in out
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
            if ra["method"] == "zero-action":  # trains nothing: exactly
                assert ret_a == ret_b, ra
            else:
                assert abs(ret_a - ret_b) <= RETURN_RTOL * abs(ret_a), (ra, rb)
        timings = json.loads((b / "timings.json").read_text())
        assert GROUP_FIELD == "vectorized_group"  # the field's name in the timings.json files written so far
        assert timings[GROUP_FIELD] == {"run": seed, "runs": 2}
        assert set(json.loads((a / "timings.json").read_text())) | {GROUP_FIELD} == set(timings)


@pytest.mark.timeout(600)
def test_stacked_offline_artefacts_match_the_sequential_ones(sweeps) -> None:
    plain, vec, _ = sweeps
    for seed in (0, 1):
        a, b = _job(plain, seed), _job(vec, seed)
        # the fallback stage is the per-run stage (its key unmarked), on the dataset of the
        # stacked behaviour policy (the only entry of its key that differs)
        seq, fallback = _artefact(a, "offline_mvr_rfqi"), _artefact(b, "offline_mvr_rfqi")
        seq_key, fb_key = (json.loads((p / "meta.json").read_text())["key"] for p in (seq, fallback))
        assert "stacked" not in fb_key and seq_key["dataset"] != fb_key["dataset"]
        same = lambda key: {k: v for k, v in key.items() if k != "dataset"}  # noqa: E731
        assert same(seq_key) == same(fb_key)
        for stage in ("offline_fqi", "offline_rfqi", "offline_mvr_fqi", "offline_mvr_rfqi"):
            seq, stacked = _artefact(a, stage), _artefact(b, stage)
            other = load_tensors(_artefact(_job(plain, 1 - seed), stage) / "loss.pt", "other seed")
            meta = json.loads((stacked / "meta.json").read_text())
            seq_meta = json.loads((seq / "meta.json").read_text())
            if stage != "offline_mvr_rfqi":
                # only equal to float rounding: stored under its own key (marked stacked), same files
                assert seq.name != stacked.name
                assert meta["key"]["stacked"] is True and meta["stacked"]["runs"] == 2
                # the sequential key, but for the dataset of the stacked SAC policy
                assert {k: v for k, v in meta["key"].items() if k not in ("stacked", "dataset")} == {
                    k: v for k, v in seq_meta["key"].items() if k != "dataset"}
            assert set(meta["files"]) == set(seq_meta["files"])
            assert (seq / "method.json").read_text() == (stacked / "method.json").read_text()
            wa, wb = load_tensors(seq / "loss.pt", "seq"), load_tensors(stacked / "loss.pt", "stacked")
            assert set(wa) == set(wb)
            floats = [k for k, v in wa.items() if isinstance(v, torch.Tensor) and v.is_floating_point()]
            gap = max(float((wa[k] - wb[k]).abs().max()) for k in floats)
            spread = max(float((wa[k] - other[k]).abs().max()) for k in floats)
            assert gap <= OFFLINE_SHARE * spread, (stage, seed, gap, spread)
        # the runs differ (their own seeds), as the sequential runs do
    w0 = load_tensors(_artefact(_job(vec, 0), "offline_fqi") / "loss.pt", "a")
    w1 = load_tensors(_artefact(_job(vec, 1), "offline_fqi") / "loss.pt", "b")
    assert any(not torch.equal(v, w1[k]) for k, v in w0.items() if isinstance(v, torch.Tensor))


@pytest.mark.timeout(600)
def test_stacked_sac_artefacts_have_the_layout_of_the_sequential_ones(sweeps) -> None:
    plain, vec, _ = sweeps
    for seed in (0, 1):
        a, b = _job(plain, seed), _job(vec, seed)
        for stage, queries in (("behavior_model", 0), ("baseline_true", 60)):
            seq, stacked = _artefact(a, stage), _artefact(b, stage)
            assert seq.name != stacked.name  # its own key: a later plain run recomputes it
            meta, seq_meta = (json.loads((p / "meta.json").read_text()) for p in (stacked, seq))
            assert meta["key"] == {**seq_meta["key"], "stacked": True}
            assert meta["stacked"]["runs"] == 2 and set(meta) == set(seq_meta) | {"stacked"}
            assert set(meta["files"]) == set(seq_meta["files"])  # actor.pt, logs/train/scalars/*.csv
            for k in ("queries", "updates", "env_steps", "projected_fraction"):
                assert meta[k] == seq_meta[k], k
            assert meta["queries"] == queries
            for log in (p / "logs" / "train" / "scalars" for p in (seq, stacked)):
                assert sorted(f.name for f in log.iterdir()) == ["alpha.csv", "loss_actor.csv", "loss_alpha.csv",
                                                                  "loss_qvalue.csv"]
            wa = load_tensors(seq / "actor.pt", "seq")
            wb = load_tensors(stacked / "actor.pt", "stacked")
            assert wa["hidden"] == wb["hidden"] and set(wa["state_dict"]) == set(wb["state_dict"])
            for key, value in wa["state_dict"].items():
                if value.is_floating_point():
                    assert (value - wb["state_dict"][key]).abs().max() <= SAC_ATOL, (stage, key)
    w0 = load_tensors(_artefact(_job(vec, 0), "baseline_true") / "actor.pt", "a")["state_dict"]
    w1 = load_tensors(_artefact(_job(vec, 1), "baseline_true") / "actor.pt", "b")["state_dict"]
    assert any(not torch.equal(v, w1[k]) for k, v in w0.items())  # each run its own seed


@pytest.mark.timeout(600)
def test_stacked_planner_artefacts_match_the_sequential_ones(sweeps) -> None:
    """MVR+FVI's actor-critic, fitted stacked (lean maths) vs per run (SACLoss): same files, the
    sequential key marked stacked, the same networks to float rounding (measured ~1e-8 after 24 updates)."""
    plain, vec, _ = sweeps
    for seed in (0, 1):
        seq, stacked = _artefact(_job(plain, seed), "planner_mvr_fvi"), _artefact(_job(vec, seed), "planner_mvr_fvi")
        meta, seq_meta = (json.loads((p / "meta.json").read_text()) for p in (stacked, seq))
        assert seq.name != stacked.name and meta["key"] == {**seq_meta["key"], "stacked": True}
        assert meta["stacked"]["runs"] == 2 and meta["queries"] == seq_meta["queries"] == 0
        assert set(meta["files"]) == set(seq_meta["files"]) == {"planner.pt", "planner.json"}
        info, seq_info = (json.loads((p / "planner.json").read_text()) for p in (stacked, seq))
        assert set(info) == set(seq_info) and info["radius_rule"] == seq_info["radius_rule"] == "none"
        assert info["final_mean_target"] == pytest.approx(seq_info["final_mean_target"], abs=1e-4)
        wa = load_tensors(seq / "planner.pt", "seq")["actor_critic"]["loss"]
        wb = load_tensors(stacked / "planner.pt", "stacked")["actor_critic"]["loss"]
        assert set(wa) == set(wb)
        for key, value in wa.items():
            if value.is_floating_point():
                assert (value - wb[key]).abs().max() <= WEIGHT_ATOL, key
    w0, w1 = (load_tensors(_artefact(_job(vec, s), "planner_mvr_fvi") / "planner.pt", "p")["actor_critic"]["loss"]
              for s in (0, 1))
    assert any(not torch.equal(v, w1[k]) for k, v in w0.items() if v.is_floating_point())  # each run its own seed


@pytest.mark.timeout(600)
def test_killed_stacked_sac_resumes_from_its_checkpoint(sweeps, tmp_path: Path) -> None:
    """A group killed during its stacked SAC resumes it from the checkpoint in its first run's work
    directory and ends with the actors of the uninterrupted sweep, bit for bit."""
    _, vec, _ = sweeps

    class Killed(RuntimeError):
        pass

    def kill(line: str) -> None:
        if line.startswith("SAC 60/60") and "stacked runs" in line:
            raise Killed(line)

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfgs = [compose(config_name="config", overrides=TINY + [METHODS, f"seed={s}", "progress=true",
                                                                 "behavior.sac.checkpoint_every=20"]) for s in (0, 1)]
    dirs = [tmp_path / "s0", tmp_path / "s1"]
    with pytest.raises(Killed):
        run_group(cfgs, dirs, log=kill)
    (checkpoint,) = (dirs[0] / "artefacts").glob("behavior_model-*.work/sac_stacked_*.pt")
    assert torch.load(checkpoint, weights_only=False)["steps"] == 50
    lines: list[str] = []
    run_group(cfgs, dirs, log=lines.append)
    assert not checkpoint.exists()  # removed with the finished stage's work directory
    for s, d in enumerate(dirs):
        for stage in ("behavior_model", "baseline_true"):
            mine, ref = _artefact(d, stage), _artefact(_job(vec, s), stage)
            assert mine.name == ref.name
            wa = load_tensors(mine / "actor.pt", "resumed")["state_dict"]
            wb = load_tensors(ref / "actor.pt", "uninterrupted")["state_dict"]
            assert all(torch.equal(v, wb[k]) for k, v in wa.items()), stage
            # every run's logs hold the uninterrupted rows, the killed attempt's before the checkpoint included
            logs = [{f.name: f.read_text() for f in sorted((p / "logs" / "train" / "scalars").glob("*.csv"))}
                    for p in (mine, ref)]
            assert logs[0] == logs[1] and logs[0], (s, stage)


@pytest.mark.timeout(600)
def test_rerun_of_a_stacked_sweep_skips_every_stage(sweeps) -> None:
    _, vec, _ = sweeps
    before = {s: (_job(vec, s) / "results.csv").read_bytes() for s in (0, 1)}
    again = _sweep(vec, "stack=[seed]", ALL_STAGES)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "[run ]" not in again.stdout
    for s in (0, 1):
        assert (_job(vec, s) / "results.csv").read_bytes() == before[s]
        assert all(e["skipped"] for e in json.loads((_job(vec, s) / "timings.json").read_text())["stages"])


def test_invalid_stack_entry_fails_before_any_work(tmp_path: Path) -> None:
    cfg = as_config(Config())
    cfg.stack = ["algo.fqi.steps"]
    with pytest.raises(ValueError, match=r"'algo.fqi.steps' cannot be stacked.*allowed keys: \['seed'"):
        validate(cfg)
    cfg.stack = ["seed", "seed"]
    with pytest.raises(ValueError, match="more than once"):
        validate(cfg)
    proc = _sweep(tmp_path / "bad", "stack=[algo.fqi.steps]")
    assert proc.returncode != 0
    assert "'algo.fqi.steps' cannot be stacked" in proc.stderr + proc.stdout
    assert not any((tmp_path / "bad").rglob("results.csv"))
    assert not any((tmp_path / "bad").rglob("artefacts"))


def test_radius_group_stacks_rfqi_and_trains_a_shared_fqi_once(tmp_path: Path) -> None:
    """A radius sweep (``stack=[algo.rfqi.rho]``) with one artefact_dir: RFQI-TV (batch floor) is
    stacked over rho, FQI (the same in both runs) trained once; the upstream stages are shared."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfgs = [compose(config_name="config", overrides=TINY + [
            "eval.methods=[FQI,RFQI]", "algo.rfqi.tv_floor=batch", f"algo.rfqi.rho={rho}",
            f"artefact_dir={tmp_path / 'shared'}", ALL_STAGES]) for rho in (0.3, 0.6)]
    lines: list[str] = []
    summaries = run_group(cfgs, [tmp_path / "rho0.3", tmp_path / "rho0.6"], log=lines.append)
    assert "[stack] offline_rfqi: 2 runs stacked, 20 updates each" in "\n".join(lines)
    assert "[stack] offline_fqi: 1 runs stacked, 20 updates each" in "\n".join(lines)
    # both runs need the same SAC (one seed): nothing to stack, the per-run stage trains it once
    assert "[stack] baseline_true: not stacked, runs per run as usual: the 2 runs share one key" in "\n".join(lines)
    sac = [[e for e in s["stages"] if e["stage"] == "baseline_true"][0] for s in summaries]
    assert sac[0]["artefact"] == sac[1]["artefact"] and [e["skipped"] for e in sac] == [False, True]
    fqi = [[e for e in s["stages"] if e["stage"] == "offline_fqi"][0] for s in summaries]
    assert fqi[0]["artefact"] == fqi[1]["artefact"] and [e["skipped"] for e in fqi] == [False, True]
    rfqi = {e["artefact"] for s in summaries for e in s["stages"] if e["stage"] == "offline_rfqi"}
    assert len(rfqi) == 2
    for rho in (0.3, 0.6):
        rows = _rows(tmp_path / f"rho{rho}" / "results.csv")
        assert {r["method"] for r in rows} == {"FQI", "RFQI", "zero-action"}


def test_sac_stages_that_cannot_be_stacked_fall_back_per_run_and_say_why() -> None:
    from torchrl_dr.config import SACConfig
    from torchrl_dr.pipeline.stages import SACStageConfig
    from torchrl_dr.pipeline.stacking import SACRequest, run_stacked_sac, sac_stack_blocker

    def never() -> None:
        raise AssertionError("a blocked stage must not be built here")

    def request(seed: int, device: str = "cpu", backend: str = "csv") -> SACRequest:
        return SACRequest("baseline_true", {"seed": seed, "steps": 10}, never,
                          SACStageConfig(sac=SACConfig(), steps=10, seed=seed, device=device), backend)

    assert sac_stack_blocker(request(0)) is None
    assert sac_stack_blocker(request(0, device="cuda:0")) == "device=cuda:0 (the stacked SAC runs on the CPU)"
    assert sac_stack_blocker(request(0, backend="tensorboard")).startswith("logger.backend=tensorboard")
    lines: list[str] = []
    done = run_stacked_sac([[request(0, backend="wandb")], [request(1)]], lines.append)
    assert done == [{}, {}]  # the runner runs both per run
    assert lines == ["[stack] baseline_true: not stacked, runs per run as usual: logger.backend=wandb "
                     "(the stacked SAC writes CSV logs only)"]


def test_an_older_runs_config_with_vectorize_reads_as_stack() -> None:
    """The root key ``stack`` was named ``vectorize``: an older run's ``.hydra/config.yaml`` holds
    ``vectorize: []``; read back, it is the config with ``stack``."""
    from omegaconf import OmegaConf

    from torchrl_dr.config import rename_old_root_keys

    old = OmegaConf.to_container(OmegaConf.structured(Config(seed=3)))
    old["vectorize"] = old.pop("stack")
    cfg = as_config(old)
    assert list(cfg.stack) == [] and "vectorize" not in cfg and cfg.seed == 3
    assert list(as_config({"vectorize": ["seed"]}).stack) == ["seed"]
    loaded = rename_old_root_keys(OmegaConf.create({"seed": 1, "vectorize": ["seed"]}))
    assert OmegaConf.to_container(loaded) == {"seed": 1, "stack": ["seed"]}
    fresh = {"stack": ["seed"]}
    assert rename_old_root_keys(fresh) is fresh
    with pytest.raises(ValueError, match=r"both \['vectorize'\] and their new names \['stack'\]"):
        rename_old_root_keys({"vectorize": [], "stack": []})


def test_stages_left_out_of_stack_stages_run_as_a_run_alone(tmp_path: Path) -> None:
    """A group with the SAC and offline stages left out of ``stack_stages`` runs them per run: their
    artefacts carry the sequential keys (no ``stacked`` mark) and every file and row is that of each
    run alone, byte for byte (FQI and RFQI-TV are stackable: only ``stack_stages`` keeps them apart)."""
    from torchrl_dr.pipeline.runner import run_pipeline

    def cfg(seed: int):
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            return compose(config_name="config", overrides=TINY + [
                "eval.methods=[FQI,RFQI]", f"seed={seed}", "stack_stages=[planner]"])

    lines: list[str] = []
    run_group([cfg(0), cfg(1)], [tmp_path / "g0", tmp_path / "g1"], log=lines.append)
    out = "\n".join(lines)
    assert "runs stacked" not in out
    assert "[stack] the SAC stages: not stacked (stack_stages=['planner']), run per run as usual" in out
    assert "[stack] the offline FQI / single-sample TV RFQI stages: not stacked" in out
    for seed in (0, 1):
        run_pipeline(cfg(seed), tmp_path / f"alone{seed}", log=lambda _: None)
        group, alone = tmp_path / f"g{seed}" / "artefacts", tmp_path / f"alone{seed}" / "artefacts"
        names = sorted(p.name for p in group.iterdir() if p.is_dir())
        assert names == sorted(p.name for p in alone.iterdir() if p.is_dir())  # the same keys (hashes)
        assert {n.rsplit("-", 1)[0] for n in names} >= {"baseline_true", "offline_fqi", "offline_rfqi"}
        for name in names:
            key = json.loads((group / name / "meta.json").read_text())["key"]
            assert "stacked" not in key, name
        for stage in ("offline_fqi", "offline_rfqi"):
            a, b = _artefact(tmp_path / f"g{seed}", stage), _artefact(tmp_path / f"alone{seed}", stage)
            assert (a / "loss.pt").read_bytes() == (b / "loss.pt").read_bytes(), stage
        a, b = _artefact(tmp_path / f"g{seed}", "baseline_true"), _artefact(tmp_path / f"alone{seed}", "baseline_true")
        assert (a / "actor.pt").read_bytes() == (b / "actor.pt").read_bytes()
        assert (tmp_path / f"g{seed}" / "results.csv").read_bytes() == (tmp_path / f"alone{seed}" / "results.csv").read_bytes()
        assert (tmp_path / f"g{seed}" / "config.yaml").read_text() == (tmp_path / f"alone{seed}" / "config.yaml").read_text()


def test_bad_stack_stages_are_refused_before_any_work(tmp_path: Path) -> None:
    """A ``stack_stages`` entry that is not a stage fails naming it and the allowed stages: in
    ``validate``, in ``run_group`` before a directory is written, and in the sweeper before any job."""
    cfg = as_config(Config())
    cfg.stack_stages = ["sac", "dataset"]
    with pytest.raises(ValueError, match=r"stack_stages=\['sac', 'dataset'\]: 'dataset' is not a stage .*"
                                         r"allowed stages: \['sac', 'offline', 'planner'\]"):
        validate(cfg)
    cfg.stack_stages = ["sac", "sac"]
    with pytest.raises(ValueError, match=r"names \['sac'\] more than once"):
        validate(cfg)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfgs = [compose(config_name="config", overrides=TINY + [f"seed={s}", "stack_stages=[offline,mvr]"])
                for s in (0, 1)]
    with pytest.raises(ValueError, match=r"'mvr' is not a stage .*allowed stages: \['sac', 'offline', 'planner'\]"):
        run_group(cfgs, [tmp_path / "r0", tmp_path / "r1"])
    assert not (tmp_path / "r0").exists() and not (tmp_path / "r1").exists()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        mixed = [compose(config_name="config", overrides=TINY + [f"seed={s}", f"stack_stages={st}"])
                 for s, st in ((0, "[sac]"), (1, "[sac,offline]"))]
    with pytest.raises(ValueError, match="stack different stages"):
        run_group(mixed, [tmp_path / "m0", tmp_path / "m1"])
    assert not (tmp_path / "m0").exists()
    proc = _sweep(tmp_path / "bad", "stack=[seed]", "stack_stages=[sac,evaluation]")
    assert proc.returncode != 0
    assert "'evaluation' is not a stage a stacked sweep can stack" in proc.stderr + proc.stdout
    assert not any((tmp_path / "bad").rglob("artefacts"))
