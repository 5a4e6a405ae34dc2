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
    "bench_actor_critic_stacked": ["--runs", "2", "--updates", "8", "--warmup", "64", "--points", "50"],
    "bench_reacher_sac": ["--steps", "20", "--repeats", "1", "--points", "30"],
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_benchmark_stdout_is_one_json_object(name, capfd, monkeypatch):
    monkeypatch.setattr(sys, "argv", [str(BENCH / f"{name}.py"), *CASES[name]])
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
