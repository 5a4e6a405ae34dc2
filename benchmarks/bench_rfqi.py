"""Gradient updates per second of FQI / RFQI on Pendulum shapes; prints one JSON object.

All methods are measured in the same run, interleaved over ``--rounds`` rounds (the best round
is reported, the machine being shared; ``updates_per_cpu_second`` divides by this process's CPU
time, a figure less sensitive to other users' load), through ``OfflineTrainer.step`` on a memory-mapped replay
buffer (sampling included). Network sizes are RFQI's: VAE 750-750 (latent 2|A|), perturbation
actor 400-300, twin critics 400-300, dual network 64-64 (single-sample TV).

Configurations: FQI (single sample), RFQI-TV single-sample (dual network eta(s, a)), and RFQI
K-sample with K = 16 for kl / chi2 / tv, with 10 candidate actions per atom (the default, BCQ's
count per next state) and with 3 per atom; each at batch 100 and 1000; and FQI, RFQI-TV single and
K-sample kl (10 per atom) with the target evaluated under bfloat16 autocast (``target_bf16``). Also FQI at batch 100 with
fused / foreach / single-tensor Adam.

Usage: python benchmarks/bench_rfqi.py [--threads 1] [--rounds 2] [--quick]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shutil
import tempfile
import time

import torch
from tensordict import TensorDict

from torchrl_dr.objectives import FQILoss, RFQILoss
from torchrl_dr.trainers import OfflineTrainer, memmap_replay_buffer
from torchrl_dr.loggers import library_logs_to_stderr

OBS_DIM, ACT_DIM, K = 3, 1, 16
COMMON = dict(action_bounds=([-2.0], [2.0]), reward_bounds=(-16.2736044, 0.0), gamma=0.99)


def _data(n: int, k: int | None, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    data = {
        "observation": torch.randn(n, OBS_DIM, generator=g),
        "action": torch.rand(n, ACT_DIM, generator=g) * 4 - 2,
        ("next", "observation"): torch.randn(n, OBS_DIM, generator=g),
        ("next", "reward"): -torch.rand(n, 1, generator=g) * 16,
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
    }
    if k is not None:
        data[("next", "observation_samples")] = torch.randn(n, k, OBS_DIM, generator=g)
        data[("next", "reward_samples")] = -torch.rand(n, k, 1, generator=g) * 16
    return TensorDict(data, [n])


def _configs() -> dict:
    cfg = {
        "fqi": (lambda: FQILoss(OBS_DIM, ACT_DIM, **COMMON), None),
        "rfqi_tv_single": (
            lambda: RFQILoss(OBS_DIM, ACT_DIM, divergence="tv", rho=0.3, sample_mode="single", **COMMON),
            None,
        ),
    }
    for div, rho in (("kl", 0.3), ("chi2", 0.3), ("tv", 0.3)):
        for n in (10, 3):
            cfg[f"rfqi_k16_{div}_n{n}"] = (
                lambda div=div, rho=rho, n=n: RFQILoss(
                    OBS_DIM, ACT_DIM, divergence=div, rho=rho, num_target_actions_per_sample=n, **COMMON
                ),
                K,
            )
    # bfloat16 autocast of the target's candidate evaluation (opt-in, see FQILoss.target_bf16).
    cfg["fqi_bf16"] = (lambda: FQILoss(OBS_DIM, ACT_DIM, target_bf16=True, **COMMON), None)
    cfg["rfqi_tv_single_bf16"] = (
        lambda: RFQILoss(
            OBS_DIM, ACT_DIM, divergence="tv", rho=0.3, sample_mode="single", target_bf16=True, **COMMON
        ),
        None,
    )
    cfg["rfqi_k16_kl_n10_bf16"] = (
        lambda: RFQILoss(OBS_DIM, ACT_DIM, divergence="kl", rho=0.3, target_bf16=True, **COMMON),
        K,
    )
    return cfg


def _measure(trainer: OfflineTrainer, min_updates: int, min_seconds: float) -> tuple[float, float]:
    """(updates per wall-clock second, updates per CPU second of this process)."""
    trainer.step()  # warm-up
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while n < min_updates or time.perf_counter() - t0 < min_seconds:
        trainer.step()
        n += 1
    return n / (time.perf_counter() - t0), n / max(time.process_time() - c0, 1e-9)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="one round, fewer updates (smoke run)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # stdout carries the JSON only
    torch.manual_seed(0)
    rounds = 1 if args.quick else args.rounds
    load_before = os.getloadavg()
    t_start = time.perf_counter()

    tmp = tempfile.mkdtemp(prefix="bench_rfqi_")
    buffers = {
        None: memmap_replay_buffer(os.path.join(tmp, "single"), max_size=20_000, data=_data(20_000, None)),
        K: memmap_replay_buffer(os.path.join(tmp, "k16"), max_size=20_000, data=_data(20_000, K)),
    }
    configs = _configs()
    best: dict[str, dict[str, float]] = {name: {} for name in configs}
    best_cpu: dict[str, dict[str, float]] = {name: {} for name in configs}
    adam: dict[str, float] = {}
    for _ in range(rounds):
        for batch in (100, 1000):
            for name, (make, k) in configs.items():
                slow = k is not None and batch == 1000
                trainer = OfflineTrainer(
                    make(), buffers[k], total_updates=10**9, batch_size=batch, progress_bar=False
                )
                ups, ups_cpu = _measure(
                    trainer,
                    min_updates=1 if args.quick else (2 if slow else 5),
                    min_seconds=0.0 if args.quick else (0.0 if slow else 2.0),
                )
                best[name][str(batch)] = max(best[name].get(str(batch), 0.0), ups)
                best_cpu[name][str(batch)] = max(best_cpu[name].get(str(batch), 0.0), ups_cpu)
        for impl in ("fused", "foreach", "single"):
            trainer = OfflineTrainer(
                configs["fqi"][0](), buffers[None], total_updates=10**9, batch_size=100,
                adam_impl=impl, progress_bar=False,
            )
            ups, _ = _measure(trainer, min_updates=3 if args.quick else 10, min_seconds=0.0 if args.quick else 2.0)
            adam[impl] = max(adam.get(impl, 0.0), ups)

    shutil.rmtree(tmp, ignore_errors=True)  # the memmap files of the two benchmark buffers
    ratio = {
        name: {b: round(best["fqi"][b] / v, 3) for b, v in per.items()} for name, per in best.items()
    }
    k_names = [n for n in best if n.startswith("rfqi_k16") and n.endswith("_n10")]
    k3_names = [n for n in best if n.startswith("rfqi_k16") and n.endswith("_n3")]
    goals = {
        "rfqi_tv_single_ge_20_per_s_at_100": best["rfqi_tv_single"]["100"] >= 20,
        "rfqi_tv_single_ge_3_per_s_at_1000": best["rfqi_tv_single"]["1000"] >= 3,
        "rfqi_tv_single_le_1.3x_fqi_time": all(v <= 1.3 for v in ratio["rfqi_tv_single"].values()),
        "k16_le_4x_fqi_time_n10": all(v <= 4 for n in k_names for v in ratio[n].values()),
        "k16_le_4x_fqi_time_n3": all(v <= 4 for n in k3_names for v in ratio[n].values()),
        "bf16_rfqi_tv_single_ge_20_per_s_at_100": best["rfqi_tv_single_bf16"]["100"] >= 20,
        "bf16_rfqi_tv_single_ge_3_per_s_at_1000": best["rfqi_tv_single_bf16"]["1000"] >= 3,
        "bf16_k16_kl_n10_le_4x_bf16_fqi_time": all(
            best["fqi_bf16"][b] / v <= 4 for b, v in best["rfqi_k16_kl_n10_bf16"].items()
        ),
    }
    print(
        json.dumps(
            {
                "benchmark": "bench_rfqi",
                "updates_per_second": {n: {b: round(v, 3) for b, v in per.items()} for n, per in best.items()},
                "updates_per_cpu_second": {
                    n: {b: round(v, 3) for b, v in per.items()} for n, per in best_cpu.items()
                },
                "time_ratio_vs_fqi": ratio,
                "fqi_b100_updates_per_second_by_adam_impl": {k: round(v, 3) for k, v in adam.items()},
                "goals_met": goals,
                "setup": {
                    "obs_dim": OBS_DIM,
                    "action_dim": ACT_DIM,
                    "K": K,
                    "rounds": rounds,
                    "torch_threads": args.threads,
                    "cpu_count": os.cpu_count(),
                    "load_average_before": [round(x, 2) for x in load_before],
                    "load_average_after": [round(x, 2) for x in os.getloadavg()],
                    "wall_seconds": round(time.perf_counter() - t_start, 1),
                    "torch": torch.__version__,
                    "python": platform.python_version(),
                    "quick": args.quick,
                },
            }
        )
    )


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
