"""End-to-end cost of an experiment: per-stage wall time, peak RSS, gradient-update share (JSON).

Runs ``python -m torchrl_dr.run experiment=<name>`` in a fresh run directory (every stage
computed, nothing reused) with ``OMP_NUM_THREADS`` / ``num_threads`` set, then prints one JSON
object built from the run's own timing log (``timings.json``):

    {"experiment", "threads", "total_wall_s", "peak_rss_mb", "gradient_update_s",
     "outside_updates_fraction", "stages": {name: {"wall_s", "peak_rss_mb", "updates",
     "updates_per_s", "queries"}},
     "methods": {label: {"stages", "wall_s", "cpu_s", "peak_rss_mb", "true_queries", "lower_bound"}}}

``methods`` is the cost table: per method of the run, the stages its result depends on
(:func:`torchrl_dr.pipeline.costs.method_stages`), their summed wall and CPU seconds, the peak RSS
among them and the true-simulator queries of its ``results.csv`` rows (training, data and, for
MPC, planning while acting).

``outside_updates_fraction`` is the share of the stages' wall time not spent in gradient updates
(MVR, data generation, evaluation, I/O). Usage:

    python benchmarks/bench_pipeline.py --experiment pendulum --threads 2
    python benchmarks/bench_pipeline.py --experiment pendulum --scale 0.1   # budgets x 0.1, extrapolated
    python benchmarks/bench_pipeline.py --from-run outputs/pendulum/seed_0    # summarise a run
    python benchmarks/bench_pipeline.py --from-archive reacher    # every published run of a system

``--from-archive <system>`` reads the committed runs of ``results/archive/<system>.tar.xz`` (the
runs behind the published rows, at their settings) and prints, per method, the mean over its
computations of one seed's wall and CPU seconds, its peak RSS and true queries, with the same per
stage (``experiments/report.py:method_cost_table``, the table REPORT.md quotes).

With ``--scale s < 1`` every budget that the experiment's cost grows with (SAC steps, dataset
size, offline training steps) is multiplied by ``s``, MVR and the evaluation grid are kept, and
``extrapolated`` holds each stage's measured cost divided by ``s`` (training and data stages are
linear in their budget; MVR and evaluation are not scaled): an extrapolation, reported beside
the measurement, not instead of it.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from torchrl_dr.loggers import library_logs_to_stderr
from torchrl_dr.pipeline.costs import method_costs

ROOT = Path(__file__).resolve().parent.parent


def summarise(run_dir: Path) -> dict:
    """The JSON summary of a finished run directory's ``timings.json`` (and, per method, its ``results.csv``)."""
    t = json.loads((run_dir / "timings.json").read_text())
    with open(run_dir / "results.csv", newline="") as fh:
        methods = method_costs(t["stages"], csv.DictReader(fh))
    stages = {}
    for e in t["stages"]:
        entry = {"wall_s": round(e["wall_s"], 2), "cpu_s": round(e.get("cpu_s", 0.0), 2),
                 "peak_rss_mb": round(e["peak_rss_mb"] or 0.0, 1), "queries": e.get("queries", 0),
                 "skipped": e["skipped"]}
        if "updates" in e:
            entry["updates"] = e["updates"]
            entry["update_s"] = round(e.get("update_s", 0.0), 2)
            entry["updates_per_s"] = round(e["updates"] / e["update_s"], 2) if e.get("update_s") else None
        stages[e["stage"] + ("" if e["stage"] not in stages else "_" + e["artefact"].rsplit("-", 1)[1][:4])] = entry
    return {
        "total_wall_s": round(t["total_wall_s"], 1),
        "total_cpu_s": round(t.get("total_cpu_s", 0.0), 1),
        "stages_wall_s": round(t.get("stages_wall_s", 0.0), 1),
        "peak_rss_mb": round(t["peak_rss_mb"], 1),
        "gradient_update_s": round(t["gradient_update_s"], 1),
        "outside_updates_fraction": round(t["outside_updates_fraction"], 4),
        "stages": stages,
        "methods": methods,
    }


SCALED_STAGES = ("behavior_model", "baseline_true", "dataset_model", "dataset_simulator", "offline_")


def scaled_overrides(experiment: str, scale: float) -> list[str]:
    """Hydra overrides multiplying the experiment's SAC steps, dataset size and offline steps by ``scale``."""
    from hydra import compose, initialize_config_module

    from torchrl_dr.config import METHOD_LABELS

    with initialize_config_module(config_module="torchrl_dr.conf", version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"experiment={experiment}"])
    sc = lambda v: max(1, round(v * scale))  # noqa: E731
    out = [f"behavior.sac.model_steps={sc(cfg.behavior.sac.model_steps)}",
           f"behavior.sac.true_steps={sc(cfg.behavior.sac.true_steps)}",
           f"behavior.dataset.num_transitions={sc(cfg.behavior.dataset.num_transitions)}"]
    out += [f"algo.{k}.steps={sc(getattr(cfg.algo, k).steps)}" for k in METHOD_LABELS]
    return out


def extrapolate(summary: dict, scale: float) -> dict:
    """Full-budget estimate: scaled stages' wall / CPU / update seconds divided by ``scale``."""
    wall = cpu = upd = 0.0
    for name, e in summary["stages"].items():
        f = (1.0 / scale) if name.startswith(SCALED_STAGES) else 1.0
        wall += e["wall_s"] * f
        cpu += e.get("cpu_s", 0.0) * f
        upd += e.get("update_s", 0.0) * f
    by_stage = {e["artefact"]: e for e in json.loads((Path(summary["run_dir"]) / "timings.json").read_text())["stages"]}
    scaled = {a: {**e, "wall_s": e["wall_s"] / scale, "cpu_s": e.get("cpu_s", 0.0) / scale}
              if e["stage"].startswith(SCALED_STAGES) else e for a, e in by_stage.items()}
    with open(Path(summary["run_dir"]) / "results.csv", newline="") as fh:
        methods = method_costs(scaled.values(), csv.DictReader(fh))
    return {"stages_wall_s": round(wall, 1), "stages_cpu_s": round(cpu, 1), "gradient_update_s": round(upd, 1),
            "outside_updates_fraction": round(1.0 - upd / wall, 4) if wall else None,
            "methods": {m: {k: c[k] for k in ("wall_s", "cpu_s", "true_queries")} for m, c in methods.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", default="pendulum")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=None, help="run directory (default: a fresh temporary one)")
    p.add_argument("--from-run", default=None, help="only summarise this finished run directory")
    p.add_argument("--from-archive", default=None, choices=("pendulum", "cartpole", "reacher"),
                   help="only summarise the archived published runs of this system")
    p.add_argument("--scale", type=float, default=1.0, help="multiply the cost-driving budgets (0 < s <= 1)")
    p.add_argument("overrides", nargs="*", help="extra hydra overrides")
    args = p.parse_args()
    if args.from_archive:
        sys.path.insert(0, str(ROOT / "experiments"))
        import report  # the report's own cost table (experiments/ is not part of the package)

        print(json.dumps({"experiment": args.from_archive, "source": f"results/archive/{args.from_archive}.tar.xz",
                          "methods": report.method_cost_table(args.from_archive)}))
        return
    if args.from_run:
        out = summarise(Path(args.from_run))
        out["run_dir"] = args.from_run
        print(json.dumps(out))
        return
    if not 0.0 < args.scale <= 1.0:
        raise SystemExit(f"--scale must be in (0, 1], got {args.scale}")
    scaled = scaled_overrides(args.experiment, args.scale) if args.scale < 1.0 else []
    run_dir = Path(args.out or tempfile.mkdtemp(prefix=f"bench_{args.experiment}_")) / "run"
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    cmd = [sys.executable, "-m", "torchrl_dr.run", f"experiment={args.experiment}", f"num_threads={args.threads}",
           "progress=false", f"hydra.run.dir={run_dir}", *scaled, *args.overrides]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout[-5000:] + proc.stderr[-5000:])
        raise SystemExit(proc.returncode)
    out = {"experiment": args.experiment, "threads": args.threads, "scale": args.scale, "run_dir": str(run_dir),
           **summarise(run_dir)}
    if args.scale < 1.0:
        out["scaled_overrides"] = scaled
        out["extrapolated"] = extrapolate(out, args.scale)
    print(json.dumps(out))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
