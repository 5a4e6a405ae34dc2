"""Puts the rows of extra runs beside the paper-settings rows in ``results/<env>/``.

Usage: ``python experiments/merge.py <env> <run name> [<run name> ...]``

For every ``outputs/<run name>/seed_<k>/`` that finished, its rows replace the rows of the same
methods (and seed) in ``results/<env>/results.csv``; the run's own files are copied to
``results/<env>/seed_<k>/<run name>/`` (results.csv, report.md, config.yaml, timings.json).
Then report.md, the plots and summary.md of ``results/<env>/`` are rebuilt from the merged CSV
(``results/collect.py``'s summary), with the stage timings of the original seeds and the new runs.
"""

from __future__ import annotations

import csv
import shutil
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "results"))
from collect import read_timings, summarise  # noqa: E402


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        raise SystemExit(__doc__)
    env, names = argv[0], argv[1:]
    dst = Path("results") / env
    if not (dst / "results.csv").exists():
        raise SystemExit(f"{dst / 'results.csv'} does not exist: collect the paper-settings runs first")
    with open(dst / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    new, timings, seeds = [], defaultdict(list), sorted({r["seed"] for r in rows})
    for seed_dir in sorted(dst.glob("seed_*")):
        if (seed_dir / "timings.json").exists():
            read_timings(seed_dir, timings)
    for name in names:
        runs = [r for r in sorted((Path("outputs") / name).glob("seed_*")) if (r / "results.csv").exists()]
        if not runs:
            raise SystemExit(f"no finished run under outputs/{name}")
        for run in runs:
            with open(run / "results.csv", newline="") as fh:
                got = list(csv.DictReader(fh))
            if {r["env"] for r in got} != {env}:
                raise SystemExit(f"{run}: rows of env {sorted({r['env'] for r in got})}, expected {env!r}")
            new += got
            out = dst / run.name / name
            out.mkdir(parents=True, exist_ok=True)
            for f in ("results.csv", "report.md", "config.yaml", "timings.json"):
                shutil.copyfile(run / f, out / f)
            read_timings(run, timings)
    replaced = {(r["method"], r["seed"]) for r in new}
    merged = [r for r in rows if (r["method"], r["seed"]) not in replaced] + new
    seeds = sorted({r["seed"] for r in merged})
    summarise(env, dst, merged, [f"seed_{s}" for s in seeds], timings)
    print(f"merged {len(new)} rows ({sorted({m for m, _ in replaced})}) into {dst / 'results.csv'}")


if __name__ == "__main__":
    main(sys.argv[1:])
