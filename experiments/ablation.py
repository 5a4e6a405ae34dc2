"""One table row per (label, method): return at nominal, grid average, large third, over seeds.

Usage: python experiments/ablation.py LABEL=SOURCE[:METHOD] [LABEL=SOURCE[:METHOD] ...]

SOURCE is a results.csv (or a run directory holding one), optionally narrowed by ``@COLUMN=VALUE``
filters: ``results/pendulum/results.csv@seed=0`` is seed 0 of the paper-settings runs, and
``results/pendulum/ablations.csv@run=pendulum_rfqi_rho0.1_seed0`` one ablation run (the ``run``
column of ablations.csv is the run's former file name under results/ablations/). METHOD (default:
the source's only method) picks one method of a multi-method source. Each source is one seed of an
ablation; giving the same LABEL several times (one SOURCE per seed) pools them into one row. A
row's numbers are the mean over its sources of each source's mean over its episodes; "large" is
the third of the perturbation grid farthest from nominal, as in experiments/claims.py. With more
than one source in a row, the grid average also carries the standard error across the sources
(seeds; :func:`torchrl_dr.eval.stats.mean_se`). Prints Markdown, one table per perturbation.
"""
from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

from torchrl_dr.eval.stats import mean_se


def _mean(xs) -> float:
    return mean_se(list(xs))[0]


def seed_stats(rows: list[dict], method: str) -> dict[str, tuple]:
    """Per perturbation of one source: (nominal, grid average, large third, smallest value, episodes)."""
    per = defaultdict(list)
    for r in rows:
        if r["method"] == method:
            per[(r["perturbation"], float(r["value"]))].append(float(r["return"]))
    out = {}
    for pert in sorted({k[0] for k in per}):
        values = sorted(v for (q, v) in per if q == pert)
        nominal = 0.0 if 0.0 in values else values[0]
        far = sorted(values, key=lambda v: abs(v - nominal))[-max(1, len(values) // 3):]
        mean = {v: _mean(per[(pert, v)]) for v in values}
        out[pert] = (mean[nominal], _mean(mean[v] for v in values), _mean(mean[v] for v in far),
                     mean[values[0]], len(per[(pert, nominal)]))
    return out


def read_source(source: str) -> tuple[Path, list[dict]]:
    """The rows of ``PATH[@COLUMN=VALUE...]`` (a CSV or a run directory holding results.csv)."""
    path, *filters = source.split("@")
    p = Path(path)
    p = p / "results.csv" if p.is_dir() else p
    if not p.is_file():
        raise SystemExit(f"no results.csv at {p}")
    with open(p, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for f in filters:
        col, sep, value = f.partition("=")
        if not sep or (rows and col not in rows[0]):
            raise SystemExit(f"{source}: filter {f!r} is not COLUMN=VALUE with a column of {p}")
        rows = [r for r in rows if r[col] == value]
    if not rows:
        raise SystemExit(f"{source}: no rows")
    return p, rows


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        raise SystemExit(__doc__)
    seeds = defaultdict(list)  # (perturbation, label) -> per-source stats, in argument order
    labels: list[str] = []
    for arg in argv:
        label, _, spec = arg.partition("=")
        source, _, method = spec.rpartition(":") if ":" in spec else (spec, "", "")
        _, rows = read_source(source)
        methods = sorted({r["method"] for r in rows})
        method = method or (methods[0] if len(methods) == 1 else "")
        if method not in methods:
            raise SystemExit(f"{source}: pick one of {methods} with {label}={source}:<method>")
        if label not in labels:
            labels.append(label)
        for pert, stats in seed_stats(rows, method).items():
            seeds[(pert, label)].append(stats)
    for pert in sorted({k[0] for k in seeds}):
        print(f"**{pert}**\n")
        print("| run | seeds | return at nominal | grid average | large third | smallest value of the grid | episodes/point/seed |")
        print("|---|---|---|---|---|---|---|")
        for label in labels:
            runs = seeds.get((pert, label))
            if not runs:
                continue
            nom, avg, large, first = (_mean(r[i] for r in runs) for i in range(4))
            _, se = mean_se([r[1] for r in runs], single=float("nan"))
            avg_s = f"{avg:.1f}" if len(runs) == 1 else f"{avg:.1f} ± {se:.1f}"
            print(f"| {label} | {len(runs)} | {nom:.1f} | {avg_s} | {large:.1f} | {first:.1f} | {runs[0][4]} |")
        print()


if __name__ == "__main__":
    main()
