"""Throughput of ``Simulator.query`` (transitions per second) at batch 1 and batch 1024.

Prints one JSON object::

    {"pendulum": {"batch_1": ..., "batch_1024": ...}, "cartpole": {...}, "reacher": {...}, ...}

Each figure is the best of ``--repeats`` timed runs of at least ``--min-time`` seconds of
back-to-back queries from fixed random (s, a) in the state/action boxes. Run with
``OMP_NUM_THREADS=1`` for single-core figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch

from torchrl_dr.envs import make_simulator
from torchrl_dr.loggers import library_logs_to_stderr
from torchrl_dr.registry import system_names


def transitions_per_second(name: str, batch: int, min_time: float, repeats: int, **kwargs) -> float:
    """Best-of-``repeats`` transitions/s of ``query`` for one simulator and batch size."""
    sim = make_simulator(name, **kwargs)
    g = torch.Generator().manual_seed(0)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    state = lo + (hi - lo) * torch.rand(batch, sim.state_dim, generator=g)
    action = alo + (ahi - alo) * torch.rand(batch, sim.action_dim, generator=g)
    sim.query(state, action)  # warm-up
    best = 0.0
    for _ in range(repeats):
        calls, start = 0, time.perf_counter()
        while True:
            sim.query(state, action)
            calls += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time:
                break
        best = max(best, calls * batch / elapsed)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--min-time", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    result: dict[str, object] = {}
    for name in system_names():
        result[name] = {
            f"batch_{b}": round(transitions_per_second(name, b, args.min_time, args.repeats), 1) for b in (1, 1024)
        }
    result["reacher_num_threads_2"] = {
        "batch_1024": round(transitions_per_second("reacher", 1024, args.min_time, args.repeats, num_threads=2), 1)
    }
    result["unit"] = "transitions/s of Simulator.query"
    result["torch_num_threads"] = torch.get_num_threads()
    result["omp_num_threads"] = os.environ.get("OMP_NUM_THREADS")
    result["cpu_count"] = os.cpu_count()
    result["machine"] = platform.machine()
    print(json.dumps(result))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
