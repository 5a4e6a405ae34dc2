"""Wall time of the SAC stages: a plain seed multirun against the same sweep with ``stack=[seed]``.

Runs, side by side in one invocation, ``python -m torchrl_dr.run -m experiment=smoke seed=0,...``
plainly (one job per seed, each SAC stage per run) and with ``stack=[seed]`` (one job, both
SAC stages stacked by :func:`torchrl_dr.trainers.sac_stacked.train_sac_stacked`), with
``behavior.sac.model_steps`` / ``true_steps`` raised to ``--steps``, ``OMP_NUM_THREADS=1`` and
``num_threads=1``, each sweep in a fresh directory. The SAC cost of a sweep is the sum over its
runs of the ``wall_s`` of their ``behavior_model`` and ``baseline_true`` stages in
``timings.json`` (in the stacked job the first run's entry holds the whole stacked training;
the others only save their artefacts). The plain and stacked sweeps alternate ``--repeats``
times, so both see the same machine load.

``loops`` (in-process, the smoke SAC settings on P^o, ``--seeds`` runs of ``--steps`` steps,
``--repeats`` interleaved rounds) splits the gain: ``train_sac`` per run with ``SACLoss`` (the
per-run stage's path), ``train_sac(update_impl="lean")`` per run (the same maths as the stacked
update, one run at a time) and ``train_sac_stacked`` (all runs at once), in seconds for all runs.

Usage: ``python benchmarks/bench_stacked_sac_sweep.py [--seeds 4] [--steps 2000] [--repeats 1] [--skip-sweeps]``.
Prints one JSON object ``{"plain": ..., "stacked": ..., "ratio": ..., "loops": ..., "setup": ...}``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAC_STAGES = ("behavior_model", "baseline_true")


def _sweep(out: Path, seeds: int, steps: int, methods: str, stack: bool) -> dict:
    cmd = [sys.executable, "-m", "torchrl_dr.run", "-m", "experiment=smoke", "num_threads=1", "eval.plot=false",
           f"behavior.sac.model_steps={steps}", f"behavior.sac.true_steps={steps}", f"eval.methods={methods}",
           "seed=" + ",".join(str(s) for s in range(seeds)), f"hydra.sweep.dir={out}"]
    if stack:
        cmd.append("stack=[seed]")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"sweep failed ({' '.join(cmd)}):\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    sac = {s: 0.0 for s in SAC_STAGES}
    runs = 0
    for timings in sorted(out.rglob("timings.json")):
        runs += 1
        for entry in json.loads(timings.read_text())["stages"]:
            if entry["stage"] in sac and not entry["skipped"]:
                sac[entry["stage"]] += float(entry["wall_s"])
    if runs != seeds:
        raise RuntimeError(f"expected {seeds} runs under {out}, found {runs} timings.json")
    stacked = (proc.stdout + proc.stderr).count("runs stacked (SAC)")
    return {"sac_wall_s": sum(sac.values()), "per_stage_wall_s": sac, "sweep_wall_s": wall,
            "stacked_sac_lines": stacked}


def _loops(seeds: int, steps: int, repeats: int) -> dict[str, list[float]]:
    import torch

    from torchrl_dr.loggers import library_logs_to_stderr

    library_logs_to_stderr()  # TorchRL's INFO lines off stdout: it holds the one JSON object
    from torchrl_dr.envs import SimulatorEnv, make_simulator
    from torchrl_dr.trainers.sac import train_sac
    from torchrl_dr.trainers.sac_stacked import train_sac_stacked

    torch.set_num_threads(1)
    kw = dict(num_envs=1, init_random_steps=50, frames_per_batch=50, batch_size=32, hidden=(32, 32))  # smoke
    env = lambda s: SimulatorEnv(make_simulator("pendulum"), seed=s)  # noqa: E731
    out: dict[str, list[float]] = {"sacloss_per_run": [], "lean_per_run": [], "stacked": []}
    for _ in range(repeats):
        for name, impl in (("sacloss_per_run", "sacloss"), ("lean_per_run", "lean")):
            t0 = time.perf_counter()
            for s in range(seeds):
                torch.manual_seed(s)
                train_sac(env(s), steps, update_impl=impl, **kw)
            out[name].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        train_sac_stacked([env(s) for s in range(seeds)], steps, seeds=list(range(seeds)), **kw)
        out["stacked"].append(time.perf_counter() - t0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=2000, help="behavior.sac.model_steps and true_steps")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--methods", default="[FQI,MVR+FQI]", help="eval.methods (both SAC stages are needed)")
    parser.add_argument("--skip-sweeps", action="store_true", help="time the in-process loops only")
    parser.add_argument("--skip-loops", action="store_true", help="time the sweeps only")
    args = parser.parse_args()
    results: dict[str, list[dict]] = {"plain": [], "stacked": []}
    if not args.skip_sweeps:
        with tempfile.TemporaryDirectory(prefix="bench-stacked-sac-") as tmp:
            for rep in range(args.repeats):
                for name, vec in (("plain", False), ("stacked", True)):
                    results[name].append(_sweep(Path(tmp) / f"{name}{rep}", args.seeds, args.steps, args.methods, vec))
    med = {k: statistics.median(r["sac_wall_s"] for r in v) for k, v in results.items() if v}
    loops = None if args.skip_loops else _loops(args.seeds, args.steps, args.repeats)
    print(json.dumps({
        **results,
        "ratio": med["plain"] / med["stacked"] if med else None,
        "loops": loops,
        "setup": {"seeds": args.seeds, "steps": args.steps, "repeats": args.repeats, "methods": args.methods,
                  "omp_num_threads": 1, "cpu_count": os.cpu_count(), "load_avg": os.getloadavg()},
    }))


if __name__ == "__main__":
    main()
