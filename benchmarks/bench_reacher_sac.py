"""Rate of the paper-scale Reacher SAC stages, extrapolated to 10^6 steps (one JSON object).

The goal: Reacher's SAC at the paper's budget (10^6 environment steps, one update per
step) in <= 2 h per run on two cores. This times the pipeline's own ``train_sac`` with the
``experiment=reacher`` SAC settings (``behavior.sac``: envs, batch, network, update ratio), on

* ``model``: the learned env ``GPModelEnv`` (mean mode) on a 2000-point GP of the Reacher
  dynamics (MVR's budget; random points here, so the benchmark needs no artefact), which is the
  ``behavior_model`` stage, and
* ``true``: the MuJoCo Reacher ``SimulatorEnv`` (the ``baseline_true`` stage),

each through TorchRL's ``SACLoss`` (``update_impl=sacloss``, the pipeline default) and through the
plain-tensor maths (``update_impl=lean``), for ``--steps`` steps after the random warm-up. The
variants alternate for ``--repeats`` rounds so that they see the same machine load; each
variant's rate is the median over rounds of steps / wall seconds of its whole call (collection,
model or simulator steps, updates), and ``hours_per_1e6_steps`` is 10^6 / rate / 3600, an
extrapolation (training is linear in the step count once the buffer is warm; the steps before the
buffer holds one batch carry no update, so short runs overstate the rate a little: about 5 % at
the default 3000 steps). The machine's state is reported beside it, because absolute rates only
mean something on an otherwise idle machine: the load average, the share of CPU time the
hypervisor stole during the timing, and ``torch.mm``'s GFLOP/s at the same thread count just
before and just after it (``machine_speed.py``; on a shared VM this moves by up to 2x within
minutes while the load average stays put).

Usage: ``python benchmarks/bench_reacher_sac.py [--steps 3000] [--repeats 2] [--threads 1]``.
Prints one JSON object ``{"model": {...}, "true": {...}, "setup": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine_speed import CpuSteal, matmul_gflops  # noqa: E402


def _sac_settings() -> dict:
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module(config_module="torchrl_dr.conf", version_base=None):
        cfg = compose(config_name="config", overrides=["experiment=reacher"])
    return OmegaConf.to_container(cfg.behavior.sac, resolve=True)


def _envs(points: int, seed: int):
    from torchrl_dr.envs import GPModelEnv, SimulatorEnv, make_simulator
    from torchrl_dr.models import GPDynamicsModel

    sim = make_simulator("reacher")
    gp = GPDynamicsModel.from_simulator(sim)
    g = torch.Generator().manual_seed(seed)
    s = sim.sample_state_space(points, generator=g)
    lo, hi = sim.action_bounds
    a = lo + (hi - lo) * torch.rand(points, lo.numel(), generator=g, dtype=lo.dtype)
    gp.add_transitions(s, a, sim.query(s, a))
    return {"model": lambda: GPModelEnv(gp, make_simulator("reacher"), mode="mean", seed=seed),
            "true": lambda: SimulatorEnv(make_simulator("reacher"), seed=seed)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="steps timed per call, after the random warm-up")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--impls", default="sacloss,lean")
    args = ap.parse_args()
    for name in ("steps", "repeats", "threads", "points"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    impls = [i for i in args.impls.split(",") if i]
    bad = [i for i in impls if i not in ("sacloss", "lean")]
    if bad or not impls:
        raise SystemExit(f"--impls={args.impls!r}: expected a comma list of sacloss, lean")
    torch.set_num_threads(args.threads)
    from torchrl_dr.loggers import library_logs_to_stderr
    from torchrl_dr.trainers.sac import train_sac

    library_logs_to_stderr()  # stdout is exactly one JSON object
    sac = _sac_settings()
    envs = _envs(args.points, 0)
    warm = int(sac["init_random_steps"])
    rates: dict[str, dict[str, list[float]]] = {e: {i: [] for i in impls} for e in envs}
    load0 = os.getloadavg()
    mm_before = matmul_gflops()
    with CpuSteal() as steal:
        for _ in range(args.repeats):
            for env_name, make_env in envs.items():
                for impl in impls:
                    torch.manual_seed(0)
                    env = make_env()
                    t0 = time.perf_counter()
                    train_sac(env, warm + args.steps, num_envs=int(sac["num_envs"]), init_random_steps=warm,
                              frames_per_batch=int(sac["frames_per_batch"]), utd_ratio=float(sac["utd_ratio"]),
                              batch_size=int(sac["batch_size"]), buffer_size=int(sac["buffer_size"]), lr=float(sac["lr"]),
                              hidden=list(sac["hidden"]), gamma=float(sac["gamma"]), tau=float(sac["tau"]),
                              update_impl=impl)
                    rates[env_name][impl].append((warm + args.steps) / (time.perf_counter() - t0))
    mm_after = matmul_gflops()
    out: dict = {}
    for env_name, per in rates.items():
        out[env_name] = {}
        for impl, r in per.items():
            rate = statistics.median(r)
            out[env_name][impl] = {"steps_per_s": round(rate, 2), "rounds": [round(x, 2) for x in r],
                                   "hours_per_1e6_steps": round(1e6 / rate / 3600, 2)}
        if {"sacloss", "lean"} <= set(per):
            out[env_name]["lean_vs_sacloss"] = round(out[env_name]["lean"]["steps_per_s"]
                                                     / out[env_name]["sacloss"]["steps_per_s"], 3)
    out["setup"] = {"steps": args.steps, "warmup_steps": warm, "repeats": args.repeats, "threads": args.threads,
                    "gp_points": args.points, "sac": {k: sac[k] for k in ("num_envs", "frames_per_batch", "utd_ratio",
                                                                       "batch_size", "hidden")},
                    "loadavg_before": [round(x, 2) for x in load0], "loadavg_after": [round(x, 2) for x in os.getloadavg()],
                    "mm256_gflops_before_after": [round(mm_before, 1), round(mm_after, 1)],
                    "cpu_steal_fraction": None if steal.fraction is None else round(steal.fraction, 4),
                    "cpu_count": os.cpu_count(), "torch": torch.__version__,
                    "cpu": platform.processor() or platform.machine(),
                    "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
