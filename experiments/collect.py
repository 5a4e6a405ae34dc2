"""Collects finished runs from ``outputs/<name>/seed_<k>/`` as the runs of ``results/<env>/`` and summarises them.

Usage: python experiments/collect.py <run name, e.g. pendulum_paper> <env, e.g. pendulum>

``results/<env>/`` gets (``experiments/aggregate.py``): results.csv (all episodes of all seeds),
timings.csv (every stage of every seed), report.md + plots built from results.csv by
``torchrl_dr.eval.report.make_report`` (mean ± s.e. over all episodes of all seeds) and
summary.md (mean over seeds of the per-seed mean return ± the standard error across seeds, the
grid averages, the queries and the stage wall times). It replaces what ``results/<env>/`` held:
runs merged beside it later go through ``experiments/merge.py``.

Per seed, the run's own results.csv, report.md, resolved config (config.yaml as the runner dumped
it, hydra's config.yaml and overrides.yaml as hydra_*.yaml) and timings.json go into
``results/archive/<env>.tar.xz`` as ``<env>/seed_<k>/`` (no datasets, checkpoints or plots).
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import archive  # noqa: E402
from aggregate import finished_runs, read_csv, run_files, summarise, timing_rows  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        raise SystemExit(__doc__)
    name, env = argv
    runs = finished_runs(name)
    if not runs:
        raise SystemExit(f"no finished run under outputs/{name}")
    rows, timing, files = [], [], {}
    for run in runs:
        seed = run.name[len("seed_"):]
        rows += read_csv(run / "results.csv")
        timing += timing_rows(run, name, seed)
        files.update({f"{env}/{run.name}/{f}": data for f, data in run_files(run, hydra=True).items()})
    summarise(env, Path("results") / env, rows, timing)
    archive.add(env, files)


if __name__ == "__main__":
    main()
