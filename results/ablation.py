"""One table row per (label, method): return at nominal, grid average, large third, over seeds.

Usage: python results/ablation.py LABEL=PATH[:METHOD] [LABEL=PATH[:METHOD] ...]

PATH is a results.csv (or a run directory holding one); METHOD (default: the CSV's only method)
picks one method of a multi-method CSV. Each CSV is one seed of our ablations; giving the same
LABEL several times (one PATH per seed) pools them into one row. A row's numbers are the mean
over its CSVs of each CSV's mean over its episodes; "large" is the third of the perturbation grid
farthest from nominal, as in results/claims.py. With more than one CSV in a row, the grid average
also carries the standard error across the CSVs (seeds). Prints Markdown, one table per
perturbation.
"""
from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

from torchrl_dr.eval.stats import mean_se


def _seed_stats(rows: list[dict], method: str) -> dict[str, tuple]:
    """Per perturbation of one CSV: (nominal, grid average, large third, smallest value, episodes)."""
    per = defaultdict(list)
    for r in rows:
        if r["method"] == method:
            per[(r["perturbation"], float(r["value"]))].append(float(r["return"]))
    out = {}
    for pert in sorted({k[0] for k in per}):
        values = sorted(v for (q, v) in per if q == pert)
        nominal = 0.0 if 0.0 in values else values[0]
        far = sorted(values, key=lambda v: abs(v - nominal))[-max(1, len(values) // 3):]
        mean = {v: sum(per[(pert, v)]) / len(per[(pert, v)]) for v in values}
        out[pert] = (mean[nominal], sum(mean.values()) / len(values), sum(mean[v] for v in far) / len(far),
                     mean[values[0]], len(per[(pert, nominal)]))
    return out


def main() -> None:
    seeds = defaultdict(list)  # (perturbation, label) -> per-CSV stats, in argument order
    labels: list[str] = []
    for arg in sys.argv[1:]:
        label, _, spec = arg.partition("=")
        path, _, method = spec.rpartition(":") if ":" in spec else (spec, "", "")
        p = Path(path)
        p = p / "results.csv" if p.is_dir() else p
        if not p.is_file():
            raise SystemExit(f"{label}: no results.csv at {p}")
        with open(p, newline="") as fh:
            rows = list(csv.DictReader(fh))
        methods = sorted({r["method"] for r in rows})
        method = method or (methods[0] if len(methods) == 1 else "")
        if method not in methods:
            raise SystemExit(f"{p}: pick one of {methods} with {label}={path}:<method>")
        if label not in labels:
            labels.append(label)
        for pert, stats in _seed_stats(rows, method).items():
            seeds[(pert, label)].append(stats)
    for pert in sorted({k[0] for k in seeds}):
        print(f"**{pert}**\n")
        print("| run | seeds | return at nominal | grid average | large third | smallest value of the grid | episodes/point/seed |")
        print("|---|---|---|---|---|---|---|")
        for label in labels:
            runs = seeds.get((pert, label))
            if not runs:
                continue
            nom, avg, large, first = (sum(r[i] for r in runs) / len(runs) for i in range(4))
            _, se = mean_se([r[1] for r in runs], single=float("nan"))
            avg_s = f"{avg:.1f}" if len(runs) == 1 else f"{avg:.1f} ± {se:.1f}"
            print(f"| {label} | {len(runs)} | {nom:.1f} | {avg_s} | {large:.1f} | {first:.1f} | {runs[0][4]} |")
        print()


if __name__ == "__main__":
    main()
