"""Gradient updates per second of Reacher's four offline methods at their published settings; one JSON object.

The methods are ``experiment=reacher``'s ``algo`` records (Table 5's best settings: MVR+RFQI and
RFQI the TV set, batch 500, the closed-form TV target), built by the offline stage's own
``build_loss`` and stepped through ``OfflineTrainer.step`` on a replay buffer of Reacher
transitions (sampling included). They are timed side by side, interleaved over ``--rounds`` rounds
(the best round is reported; on a shared VM the rate moves between windows). Beside each rate is the
hours its published budget (``steps``) costs at that rate on one run, which is what the
``reacher_paper`` preset pays per seed. The ``torch.mm`` rate before and after the timing and the
hypervisor's steal say which window of the machine the rates come from (``machine_speed.py``).

Usage: python benchmarks/bench_offline_reacher.py [--threads 1] [--rounds 2] [--min-time 8]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_stacked import _buffer, _reacher_data  # noqa: E402
from machine_speed import CpuSteal, matmul_gflops  # noqa: E402

METHODS = ("mvr_rfqi", "mvr_fqi", "rfqi", "fqi")


def _trainers(batch: int | None) -> tuple[dict, dict]:
    """``{method: OfflineTrainer}`` at the reacher experiment's records, and the records."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from torchrl_dr.config import register_configs
    from torchrl_dr.pipeline.stages.offline import algo_record, build_loss
    from torchrl_dr.trainers import OfflineTrainer

    register_configs()
    with initialize_config_module(config_module="torchrl_dr.conf", version_base="1.3"):
        cfg = compose(config_name="config", overrides=["experiment=reacher"])
    algo = algo_record(OmegaConf.to_object(cfg.algo))
    env = OmegaConf.to_container(cfg.env, resolve=True)
    data = _reacher_data()
    trainers, records = {}, {}
    for name in METHODS:
        rec = OmegaConf.to_container(cfg.algo[name], resolve=True)
        size = int(rec["batch_size"]) if batch is None else batch
        torch.manual_seed(0)
        trainers[name] = OfflineTrainer(build_loss(rec, algo, env, 0), _buffer(data, size), total_updates=10**9,
                                        batch_size=size, lr=float(cfg.algo.lr), adam_impl="fused", progress_bar=False,
                                        seed=0)
        records[name] = {"steps": int(rec["steps"]), "batch_size": size, "robust": bool(rec["robust"]),
                         "divergence": rec.get("divergence") if rec["robust"] else None, "data": rec["data"]}
    return trainers, records


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds (the best is reported)")
    p.add_argument("--min-time", type=float, default=8.0, help="seconds each method is timed per round")
    p.add_argument("--batch", type=int, default=None, help="override the published batch (tests only)")
    args = p.parse_args()
    if args.threads < 1 or args.rounds < 1 or not args.min_time > 0 or (args.batch is not None and args.batch < 1):
        raise SystemExit(f"expected --threads >= 1, --rounds >= 1, --min-time > 0, --batch >= 1; got {vars(args)}")
    torch.set_num_threads(args.threads)
    from torchrl_dr.loggers import library_logs_to_stderr

    library_logs_to_stderr()
    trainers, records = _trainers(args.batch)
    for trainer in trainers.values():  # warm-up: first-call allocations, lazy modules
        for _ in range(2):
            trainer.step()
    load_before = os.getloadavg()
    mm_before = matmul_gflops()
    best = {name: 0.0 for name in METHODS}
    with CpuSteal() as steal:
        for _ in range(args.rounds):
            for name, trainer in trainers.items():
                n, t0 = 0, time.perf_counter()
                while n < 2 or time.perf_counter() - t0 < args.min_time:
                    trainer.step()
                    n += 1
                best[name] = max(best[name], n / (time.perf_counter() - t0))
    mm_after = matmul_gflops()
    methods = {name: {**records[name], "updates_per_s": round(best[name], 3),
                      "budget_hours": round(records[name]["steps"] / best[name] / 3600, 3)} for name in METHODS}
    print(json.dumps({
        "experiment": "reacher", "methods": methods,
        "per_seed_hours": round(sum(m["budget_hours"] for m in methods.values()), 3),
        "setup": {"threads": args.threads, "rounds": args.rounds, "min_time_s": args.min_time,
                  "torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                  "load_avg_1min_before_after": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
                  "mm256_gflops_before_after": [round(mm_before, 1), round(mm_after, 1)],
                  "cpu_steal_fraction": steal.fraction},
    }))


if __name__ == "__main__":
    main()
