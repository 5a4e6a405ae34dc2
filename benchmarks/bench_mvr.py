"""MVR query cost on a Reacher-sized problem: incremental V updates vs a naive per-query refit.

Reacher-sized: 10-D inputs (8 state + 2 action), 8 outputs with their own ARD length-scales (the
shipped Reacher hyperparameters), m = 4096 candidates, queries of the Reacher simulator.

* incremental: :class:`torchrl_dr.collectors.MVRCollector` (V = L^{-1}k(X, C) grown by one row per
  query: O(n·m) per output and query);
* naive: the same Algorithm 1 with, at every query, a fresh Cholesky of K + λI (O(n³)) and a fresh
  V = L^{-1}k(X, C) (O(n²·m)) on the same pool; its picks are compared with the incremental ones.

Prints one JSON object::

    {"incremental_s", "naive_s", "speedup", "queries", "same_picks", "incremental_2000_s",
     "incremental_2000_f64_s", ...}

Goals: speedup >= 30 for 500 queries; 2000 incremental queries < 60 s on 2 cores. The
machine is shared: the 1-minute load average before and after is reported.

``--device cuda`` runs the GP, MVR's V / sigma^2 / candidate pool and the naive refit on the GPU
(the simulator stays on the CPU, as in the pipeline); it is refused up front on a machine
without CUDA. The JSON names the device (and the GPU's name off the CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch

from torchrl_dr.collectors import MVRCollector
from torchrl_dr.config import validate_device
from torchrl_dr.envs import make_simulator
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.loggers import library_logs_to_stderr


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _incremental(sim, budget: int, m: int, seed: int, pool_dtype: torch.dtype,
                 device: torch.device = torch.device("cpu")) -> tuple[float, MVRCollector]:
    model = GPDynamicsModel.from_simulator(sim, hyperparams="reacher")
    if device.type != "cpu":
        model = model.to(device)
    col = MVRCollector(sim, model, budget, num_candidates=m, seed=seed, pool_dtype=pool_dtype, progress=False)
    _sync(device)
    t0 = time.perf_counter()
    col.run()
    _sync(device)
    return time.perf_counter() - t0, col


def _naive(sim, budget: int, pool: torch.Tensor) -> tuple[float, torch.Tensor]:
    """Algorithm 1 with a full refit of the posterior over the pool at every query (on the pool's device)."""
    device = pool.device
    model = GPDynamicsModel.from_simulator(sim, hyperparams="reacher")
    if device.type != "cpu":
        model = model.to(device)
    noise_var = model.noise_var[:, None, None]
    alpha2 = (model.signal_std**2)[:, None]
    xs, ys = [], []
    t0 = time.perf_counter()
    for _ in range(budget):
        if xs:
            X = torch.stack(xs)
            K = model.kernel(X, X) + noise_var * torch.eye(len(xs), dtype=torch.float64, device=device)
            L = torch.linalg.cholesky(K)
            V = torch.linalg.solve_triangular(L, model.kernel(X, pool), upper=False)
            sigma2 = alpha2 - (V * V).sum(1)
        else:
            sigma2 = alpha2.expand(-1, pool.shape[0])
        j = int(torch.argmax(sigma2.clamp_min(0).sum(0)))
        s, a = model.denormalize_input(pool[j])
        s, a = s.to(sim.dtype), a.to(sim.dtype)
        s_next = sim.query(s.cpu(), a.cpu()).to(device)  # the simulator lives on the CPU
        xs.append(pool[j])
        ys.append(model.normalize_delta(s, s_next))
    _sync(device)
    elapsed = time.perf_counter() - t0
    return elapsed, torch.stack(xs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=500)
    parser.add_argument("--long-queries", type=int, default=2000)
    parser.add_argument("--candidates", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-naive", action="store_true")
    parser.add_argument("--device", default="cpu", help="where the GP and MVR compute (cpu, cuda, cuda:1, ...)")
    args = parser.parse_args()
    device = validate_device(args.device, "--device")  # refused before any work when absent
    load_before = os.getloadavg()[0]
    sim = make_simulator("reacher")
    res: dict[str, object] = {"queries": args.queries, "candidates": args.candidates, "inputs": 10, "outputs": 8,
                              "device": str(device)}
    if device.type == "cuda":
        res["gpu"] = torch.cuda.get_device_name(device)
    inc_s, col = _incremental(sim, args.queries, args.candidates, args.seed, torch.float64, device)
    res["incremental_s"] = round(inc_s, 3)
    inc32_s, col32 = _incremental(sim, args.queries, args.candidates, args.seed, torch.float32, device)
    res["incremental_f32_s"] = round(inc32_s, 3)
    picks = col.model.train_inputs
    res["f32_same_picks"] = float((col32.model.train_inputs == picks).all(-1).double().mean())
    if not args.skip_naive:
        naive_s, naive_picks = _naive(sim, args.queries, col.pool)
        res["naive_s"] = round(naive_s, 3)
        res["speedup"] = round(naive_s / inc_s, 1)
        res["same_picks"] = float((naive_picks == picks).all(-1).double().mean())
    long32_s, _ = _incremental(sim, args.long_queries, args.candidates, args.seed, torch.float32, device)
    res["incremental_2000_s"] = round(long32_s, 3)
    long64_s, _ = _incremental(sim, args.long_queries, args.candidates, args.seed, torch.float64, device)
    res["incremental_2000_f64_s"] = round(long64_s, 3)
    res["long_queries"] = args.long_queries
    res["load_avg_1min_before_after"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    res["torch_threads"] = torch.get_num_threads()
    res["cpus"] = os.cpu_count()
    res["machine"] = platform.processor() or platform.machine()
    print(json.dumps(res))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
