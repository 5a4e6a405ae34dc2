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

With ``--processes P`` (P > 1), each round also times P concurrent runs, spawned processes of
``--threads-each`` threads that start timing together: ``parallel.<env>.<impl>.steps_per_s`` is
their summed rate, the machine's SAC throughput when its cores train P runs at once (how the
paper-budget campaign runs its seeds), and ``hours_per_1e6_steps`` what 10^6 steps then cost;
``vs_one_run`` is that throughput over the one run's of the same round set. With ``--stacked S``
(S > 1), each round also times S runs trained stacked in this process at ``--threads`` threads
(``train_sac_stacked``, the lean maths): ``stacked.<env>.steps_per_s`` is their summed rate and
``vs_one_run`` that over the one lean run's, so one invocation says which way of spending the
cores on several seeds is fastest.

Usage: ``python benchmarks/bench_reacher_sac.py [--steps 3000] [--repeats 2] [--threads 1]
[--processes 1] [--threads-each 1] [--stacked 1]``. Prints one JSON object ``{"model": {...},
"true": {...}, ["parallel": {...},] ["stacked": {...},] "setup": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine_speed import CpuSteal, matmul_gflops  # noqa: E402


def _sac_settings():
    """The ``experiment=reacher`` SAC settings (``behavior.sac``) as a :class:`~torchrl_dr.trainers.sac.SACSettings`."""
    from hydra import compose, initialize_config_module

    from torchrl_dr.trainers.sac import SACSettings

    with initialize_config_module(config_module="torchrl_dr.conf", version_base=None):
        cfg = compose(config_name="config", overrides=["experiment=reacher"])
    return SACSettings.of(cfg.behavior.sac)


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


def _timed_rate(make_env, impl: str, sac, steps: int) -> float:
    """Steps per second of one ``train_sac`` call of ``steps`` steps after the random warm-up."""
    from torchrl_dr.trainers.sac import train_sac

    total = sac.init_random_steps + steps
    torch.manual_seed(0)
    env = make_env()
    t0 = time.perf_counter()
    train_sac(env, total, sac, update_impl=impl)
    return total / (time.perf_counter() - t0)


def _stacked_rate(make_env, sac, steps: int, runs: int) -> float:
    """Summed steps per second of ``runs`` SAC runs trained stacked in this process (``train_sac_stacked``)."""
    from torchrl_dr.trainers.sac_stacked import train_sac_stacked

    total = sac.init_random_steps + steps
    torch.manual_seed(0)
    envs = [make_env() for _ in range(runs)]
    t0 = time.perf_counter()
    train_sac_stacked(envs, total, sac, seeds=list(range(runs)))
    return runs * total / (time.perf_counter() - t0)


#: seconds a concurrent run waits for the others to be ready before it gives up
BARRIER_TIMEOUT_S = 600.0


def _parallel_worker(env_name: str, impl: str, steps: int, points: int, threads: int, barrier, results) -> None:
    """One of the concurrent processes: builds its env, waits for the others, then times one call."""
    torch.set_num_threads(threads)
    from torchrl_dr.loggers import library_logs_to_stderr

    library_logs_to_stderr()
    sac = _sac_settings()
    make_env = _envs(points, 0)[env_name]
    barrier.wait(timeout=BARRIER_TIMEOUT_S)  # every process times the same window of the machine
    results.put(_timed_rate(make_env, impl, sac, steps))


def _parallel_rates(env_name: str, impl: str, args) -> list[float]:
    """Per-process rates of ``--processes`` concurrent runs at ``--threads-each`` threads each (spawned)."""
    import multiprocessing as mp

    from bench_reacher_sac import _parallel_worker as worker  # importable by the spawned children

    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(args.processes), ctx.Queue()
    procs = [ctx.Process(target=worker, args=(env_name, impl, args.steps, args.points, args.threads_each,
                                                barrier, results)) for _ in range(args.processes)]
    for proc in procs:
        proc.start()
    rates: list[float] = []
    try:
        while len(rates) < len(procs):
            try:
                rates.append(results.get(timeout=1.0))
            except queue.Empty:  # a child that died before reporting would leave the others waiting
                dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    raise RuntimeError(f"a benchmark process exited with code {dead[0]} before reporting its rate")
    finally:
        for proc in procs:
            if len(rates) < len(procs):
                proc.terminate()
            proc.join()
    return rates


def _summary(rates: list[float]) -> dict:
    rate = statistics.median(rates)
    return {"steps_per_s": round(rate, 2), "rounds": [round(x, 2) for x in rates],
            "hours_per_1e6_steps": round(1e6 / rate / 3600, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="steps timed per call, after the random warm-up")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--impls", default="sacloss,lean")
    ap.add_argument("--processes", type=int, default=1,
                    help="also time this many concurrent runs (spawned processes) per round; 1: none")
    ap.add_argument("--threads-each", type=int, default=1, help="torch threads of each concurrent run")
    ap.add_argument("--stacked", type=int, default=1,
                    help="also time this many runs trained stacked in one process at --threads threads; 1: none")
    args = ap.parse_args()
    for name in ("steps", "repeats", "threads", "points", "processes", "threads_each", "stacked"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    impls = [i for i in args.impls.split(",") if i]
    bad = [i for i in impls if i not in ("sacloss", "lean")]
    if bad or not impls:
        raise SystemExit(f"--impls={args.impls!r}: expected a comma list of sacloss, lean")
    torch.set_num_threads(args.threads)
    from torchrl_dr.loggers import library_logs_to_stderr

    library_logs_to_stderr()  # stdout is exactly one JSON object
    sac = _sac_settings()
    envs = _envs(args.points, 0)
    warm = sac.init_random_steps
    rates: dict[str, dict[str, list[float]]] = {e: {i: [] for i in impls} for e in envs}
    parallel: dict[str, dict[str, list[list[float]]]] = {e: {i: [] for i in impls} for e in envs}
    stacked: dict[str, list[float]] = {e: [] for e in envs}
    load0 = os.getloadavg()
    mm_before = matmul_gflops()
    with CpuSteal() as steal:
        for _ in range(args.repeats):  # the variants alternate, so that they see the same machine
            for env_name, make_env in envs.items():
                for impl in impls:
                    rates[env_name][impl].append(_timed_rate(make_env, impl, sac, args.steps))
                    if args.processes > 1:
                        parallel[env_name][impl].append(_parallel_rates(env_name, impl, args))
                if args.stacked > 1:
                    stacked[env_name].append(_stacked_rate(make_env, sac, args.steps, args.stacked))
    mm_after = matmul_gflops()
    out: dict = {}
    for env_name, per in rates.items():
        out[env_name] = {impl: _summary(r) for impl, r in per.items()}
        if {"sacloss", "lean"} <= set(per):
            out[env_name]["lean_vs_sacloss"] = round(out[env_name]["lean"]["steps_per_s"]
                                                     / out[env_name]["sacloss"]["steps_per_s"], 3)
    if args.processes > 1:
        out["parallel"] = {"processes": args.processes, "threads_each": args.threads_each}
        for env_name, per in parallel.items():
            out["parallel"][env_name] = {}
            for impl, rounds in per.items():
                entry = _summary([sum(r) for r in rounds])  # the machine's aggregate SAC steps per second
                entry["per_process_steps_per_s"] = [[round(x, 2) for x in r] for r in rounds]
                entry["vs_one_run"] = round(entry["steps_per_s"] / out[env_name][impl]["steps_per_s"], 3)
                out["parallel"][env_name][impl] = entry
    if args.stacked > 1:
        out["stacked"] = {"runs": args.stacked, "threads": args.threads}
        for env_name, r in stacked.items():
            entry = _summary(r)  # the S runs' summed SAC steps per second
            if "lean" in out[env_name]:  # the stacked update is the lean maths
                entry["vs_one_run"] = round(entry["steps_per_s"] / out[env_name]["lean"]["steps_per_s"], 3)
            out["stacked"][env_name] = entry
    out["setup"] = {"steps": args.steps, "warmup_steps": warm, "repeats": args.repeats, "threads": args.threads,
                    "gp_points": args.points, "sac": {k: getattr(sac, k) for k in ("num_envs", "frames_per_batch", "utd_ratio",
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
