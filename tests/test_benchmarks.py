"""Every cheap benchmark, with tiny arguments, prints exactly one JSON object on stdout.

The scripts run in-process (``runpy``, as ``__main__``) so the test pays no interpreter start-up;
pytest's ``capfd`` captures file descriptor 1, which also holds what libraries write to the
stdout stream (TorchRL's console handler) and what tqdm would write there.
"""

from __future__ import annotations

import json
import logging
import runpy
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"

CASES = {
    "bench_simulators": ["--min-time", "0.01", "--repeats", "1"],
    "bench_model_env": ["--train", "40", "--batch", "16", "--min-time", "0.01", "--repeats", "1"],
    "bench_mvr": ["--queries", "10", "--long-queries", "20", "--candidates", "64", "--skip-naive"],
    "fit_gp_hyperparams": ["--system", "pendulum", "--fit-points", "40", "--test-points", "40", "--iterations", "2"],
    "bench_stacked_sac_sweep": ["--seeds", "2", "--steps", "60", "--skip-sweeps"],  # the in-process loops only
    "bench_reacher_sac": ["--steps", "20", "--repeats", "1", "--points", "30"],
    "profile_sac_update": ["--updates", "2", "--threads", "1", "--top", "3"],
}


#: bench_stacked at a tiny scale: every stage, S = 1, 4, 8, one round (the sizes are the flags')
STACKED_TINY = ["--rounds", "1", "--min-time", "0.01", "--offline-batch", "16", "--sac-batch", "16", "--dataset", "500",
                "--ac-updates", "8", "--ac-warmup", "64", "--gp-points", "50", "--ac-episodes", "1", "--skip-extras"]


def _run_benchmark(name: str, args: list[str], capfd, monkeypatch) -> dict:
    """Runs ``benchmarks/<name>.py args`` in-process; returns the one JSON object it printed."""
    monkeypatch.setattr(sys, "argv", [str(BENCH / f"{name}.py"), *args])
    threads = torch.get_num_threads()
    level = logging.getLogger("torchrl").level
    try:
        runpy.run_path(str(BENCH / f"{name}.py"), run_name="__main__")
    finally:  # nothing a benchmark sets in-process leaks into the tests after it
        torch.set_num_threads(threads)
        logging.getLogger("torchrl").setLevel(level)
    out = capfd.readouterr().out
    assert isinstance(json.loads(out), dict), out[:500]
    assert out.count("\n") == 1  # one line: the object
    return json.loads(out)


@pytest.mark.parametrize("name", sorted(CASES))
def test_benchmark_stdout_is_one_json_object(name, capfd, monkeypatch):
    _run_benchmark(name, CASES[name], capfd, monkeypatch)


def test_bench_stacked_reports_every_stage_at_s_1_4_8_with_a_decision(capfd, monkeypatch):
    res = _run_benchmark("bench_stacked", STACKED_TINY, capfd, monkeypatch)
    margin = 1.2  # the default --margin
    for stage in ("sac", "actor_critic", "fqi", "rfqi_tv"):
        entry = res[stage]
        per_run = entry["per_run_updates_per_s"]
        assert set(per_run) == {"single", "1", "4", "8"} and all(v > 0 for v in per_run.values()), stage
        assert set(entry["vs_S1"]) == {"4", "8"} and set(entry["vs_single"]) == {"1", "4", "8"}
        assert entry["vs_S1"]["8"] == pytest.approx(per_run["8"] / per_run["1"], rel=1e-2)
        assert entry["vs_single"]["8"] == pytest.approx(per_run["8"] / per_run["single"], rel=1e-2)
        assert isinstance(entry["stack"], bool)
        assert entry["stack"] == (per_run["8"] / per_run["single"] >= margin), stage
    offline = res["fqi"]["stack"] and res["rfqi_tv"]["stack"]
    assert res["stack_stages"] == [s for s, on in (("sac", res["sac"]["stack"]), ("offline", offline),
                                                   ("planner", res["actor_critic"]["stack"])) if on]
    setup = res["setup"]
    assert setup["rounds"] == 1 and setup["cores"] >= 1 and len(setup["load_avg_1min_before_after"]) == 2
    assert setup["torch"] == torch.__version__ and setup["torch_threads"] == 1
    # the published Reacher planner settings, whatever the tiny schedule
    ac = setup["actor_critic"]
    assert (ac["target"], ac["update_impl"], ac["history"], ac["batch_size"]) == ("gain", "lean", True, 256)


def test_bench_reacher_sac_reports_concurrent_and_stacked_runs_and_the_machine_speed_beside_its_rates(capfd, monkeypatch):
    res = _run_benchmark("bench_reacher_sac", ["--steps", "10", "--repeats", "1", "--points", "20", "--impls", "lean",
                                               "--processes", "2", "--stacked", "2"], capfd, monkeypatch)
    assert (res["stacked"]["runs"], res["stacked"]["threads"]) == (2, 1)
    for env in ("model", "true"):
        entry = res["stacked"][env]
        assert entry["steps_per_s"] > 0 and len(entry["rounds"]) == 1
        assert entry["vs_one_run"] == pytest.approx(entry["steps_per_s"] / res[env]["lean"]["steps_per_s"], rel=1e-2)
    par = res["parallel"]
    assert (par["processes"], par["threads_each"]) == (2, 1)
    for env in ("model", "true"):
        entry = par[env]["lean"]
        assert len(entry["per_process_steps_per_s"]) == 1 and len(entry["per_process_steps_per_s"][0]) == 2
        assert entry["steps_per_s"] == pytest.approx(sum(entry["per_process_steps_per_s"][0]), abs=0.02)
        assert entry["vs_one_run"] == pytest.approx(entry["steps_per_s"] / res[env]["lean"]["steps_per_s"], rel=1e-2)
    setup = res["setup"]
    assert len(setup["mm256_gflops_before_after"]) == 2 and all(g > 0 for g in setup["mm256_gflops_before_after"])
    assert setup["cpu_steal_fraction"] is None or 0.0 <= setup["cpu_steal_fraction"] <= 1.0
    assert set(res["model"]) == set(res["true"]) == {"lean"}


def test_machine_speed_probes_refuse_bad_sizes_and_measure_a_block(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    import machine_speed
    with pytest.raises(ValueError, match=r"n=0"):
        machine_speed.matmul_gflops(0)
    with pytest.raises(ValueError, match=r"min_time=0"):
        machine_speed.matmul_gflops(8, min_time=0)
    assert machine_speed.matmul_gflops(16, min_time=0.01) > 0
    with machine_speed.CpuSteal() as steal:
        sum(range(10**6))
    assert steal.fraction is None or 0.0 <= steal.fraction <= 1.0


def test_bench_reacher_sac_concurrent_runs_fail_fast_when_a_process_dies(monkeypatch):
    """A concurrent run that dies before reporting (here: an env name that does not exist) raises,
    naming its exit code, instead of leaving the benchmark waiting on the others."""
    import argparse

    monkeypatch.syspath_prepend(str(BENCH))
    import bench_reacher_sac

    args = argparse.Namespace(processes=2, steps=5, points=10, threads_each=1)
    with pytest.raises(RuntimeError, match=r"exited with code 1 before reporting"):
        bench_reacher_sac._parallel_rates("no_such_env", "lean", args)


def test_bench_offline_reacher_times_the_four_published_methods_and_their_budgets(capfd, monkeypatch):
    res = _run_benchmark("bench_offline_reacher", ["--rounds", "1", "--min-time", "0.01", "--batch", "16"], capfd,
                         monkeypatch)
    assert set(res["methods"]) == {"mvr_rfqi", "mvr_fqi", "rfqi", "fqi"}
    published = {"mvr_rfqi": 10000, "mvr_fqi": 20000, "rfqi": 40000, "fqi": 20000}  # conf/algo/reacher.yaml
    for name, m in res["methods"].items():
        assert m["steps"] == published[name] and m["batch_size"] == 16 and m["updates_per_s"] > 0
        assert abs(m["budget_hours"] - m["steps"] / m["updates_per_s"] / 3600) <= 1e-3 * m["budget_hours"] + 1e-3
    assert res["methods"]["rfqi"]["robust"] and res["methods"]["rfqi"]["divergence"] == "tv"
    assert res["methods"]["mvr_fqi"]["data"] == "model" and not res["methods"]["fqi"]["robust"]
    assert res["per_seed_hours"] == pytest.approx(sum(m["budget_hours"] for m in res["methods"].values()), abs=1e-2)
    assert len(res["setup"]["mm256_gflops_before_after"]) == 2
