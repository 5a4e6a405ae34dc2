"""Where the time of one lean SAC update goes on this machine (one JSON object).

The lean update (:class:`~torchrl_dr.trainers.sac_stacked_update.StackedSAC`, S = 1) at the
paper's Reacher settings (batch 256, 256 × 256 actor and twin critics), on random data of
``benchmarks/bench_stacked.py``'s shapes, is timed for ``--updates`` updates and then profiled
(``torch.profiler``, with flop counts) for as many. The JSON gives:

* ``ms_per_update`` and ``hours_per_1e6_updates`` (updates only: no env step, no collection);
* ``matmul``: the self time, calls and profiler-counted GFLOP of the matrix products (``mm``,
  ``bmm``, ``addmm``, ``baddbmm``) per update, their share of the update's self time, their rate,
  and that rate as a fraction of ``peak_mm_gflops`` (``torch.mm`` of two 256 × 256 matrices at the
  same thread count, measured in the same run); ``matmul_at_peak_ms`` is the least time those
  products could take;
* ``top_ops``: the ``--top`` ops by self time, per update.

Usage: ``python benchmarks/profile_sac_update.py [--updates 100] [--threads 2] [--top 12]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_stacked  # noqa: E402  (the shapes and the SAC loss the stacking benchmark uses)
from machine_speed import matmul_gflops  # noqa: E402

from torchrl_dr.loggers import library_logs_to_stderr  # noqa: E402
from torchrl_dr.trainers.sac_stacked_update import StackedSAC  # noqa: E402

MATMULS = ("aten::mm", "aten::bmm", "aten::addmm", "aten::baddbmm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--top", type=int, default=12)
    args = ap.parse_args()
    for name in ("updates", "threads", "batch", "top"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()[0]
    obs_dim, act_dim, n = bench_stacked.OBS, bench_stacked.ACT, bench_stacked.N
    g = torch.Generator().manual_seed(0)
    data = TensorDict({
        "observation": torch.randn(n, obs_dim, generator=g),
        "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
        ("next", "observation"): torch.randn(n, obs_dim, generator=g),
        ("next", "reward"): torch.randn(n, 1, generator=g),
        ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])
    sac = StackedSAC.from_losses([bench_stacked._sac_loss(0)], [torch.Generator().manual_seed(1)],
                                 gamma=0.99, tau=0.005, lr=1e-3)
    step = bench_stacked._stacked_sac_step(sac, data, args.batch)
    for _ in range(min(20, args.updates)):
        step()
    t0 = time.perf_counter()
    for _ in range(args.updates):
        step()
    per_update = (time.perf_counter() - t0) / args.updates
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        for _ in range(args.updates):
            step()
    events = prof.key_averages()
    total_self_us = sum(e.self_cpu_time_total for e in events)
    mm = [e for e in events if e.key in MATMULS]
    mm_us = sum(e.self_cpu_time_total for e in mm)
    mm_flop = sum(e.flops for e in mm)
    peak = matmul_gflops()
    rate = mm_flop / (mm_us * 1e-6) / 1e9 if mm_us else 0.0
    top = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[: args.top]
    per = float(args.updates)
    print(json.dumps({
        "ms_per_update": round(1e3 * per_update, 3),
        "hours_per_1e6_updates": round(per_update * 1e6 / 3600, 3),
        "matmul": {
            "self_ms_per_update": round(mm_us / per / 1e3, 3),
            "calls_per_update": round(sum(e.count for e in mm) / per, 1),
            "gflop_per_update": round(mm_flop / per / 1e9, 4),
            "fraction_of_self_time": round(mm_us / total_self_us, 3) if total_self_us else None,
            "gflops": round(rate, 1),
            "fraction_of_peak": round(rate / peak, 3) if peak else None,
            "at_peak_ms": round(mm_flop / per / (peak * 1e9) * 1e3, 3) if peak else None,
        },
        "peak_mm_gflops": round(peak, 1),
        "top_ops": [{"op": e.key, "self_ms_per_update": round(e.self_cpu_time_total / per / 1e3, 3),
                     "calls_per_update": round(e.count / per, 1)} for e in top],
        "setup": {"batch": args.batch, "hidden": [256, 256], "obs_dim": obs_dim, "act_dim": act_dim,
                  "updates": args.updates, "torch_threads": torch.get_num_threads(),
                  "cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__,
                  "load_avg_1min_before_after": [round(load_before, 2), round(os.getloadavg()[0], 2)]},
    }))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
