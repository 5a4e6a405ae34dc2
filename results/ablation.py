"""One table row per (label, results.csv, method): return at nominal, grid average, large third.

Usage: python results/ablation.py LABEL=PATH[:METHOD] [LABEL=PATH[:METHOD] ...]

PATH is a results.csv (or a run directory holding one); METHOD (default: the CSV's only method)
picks one method of a multi-method CSV. Numbers are means over the CSV's episodes (one seed per
CSV in our ablations); "large" is the third of the perturbation grid farthest from nominal, as in
results/claims.py. Prints Markdown, one table per perturbation.
"""
from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path


def main() -> None:
    table = defaultdict(list)  # perturbation -> rows
    for arg in sys.argv[1:]:
        label, _, spec = arg.partition("=")
        path, _, method = spec.partition(":")
        p = Path(path)
        p = p / "results.csv" if p.is_dir() else p
        with open(p, newline="") as fh:
            rows = list(csv.DictReader(fh))
        methods = sorted({r["method"] for r in rows})
        method = method or (methods[0] if len(methods) == 1 else "")
        if method not in methods:
            raise SystemExit(f"{p}: pick one of {methods} with {label}={path}:<method>")
        per = defaultdict(list)
        for r in rows:
            if r["method"] == method:
                per[(r["perturbation"], float(r["value"]))].append(float(r["return"]))
        for pert in sorted({k[0] for k in per}):
            values = sorted(v for (q, v) in per if q == pert)
            nominal = 0.0 if 0.0 in values else values[0]
            far = sorted(values, key=lambda v: abs(v - nominal))[-max(1, len(values) // 3):]
            mean = {v: sum(per[(pert, v)]) / len(per[(pert, v)]) for v in values}
            table[pert].append((label, mean[nominal], sum(mean.values()) / len(values),
                                sum(mean[v] for v in far) / len(far), mean[values[0]], len(per[(pert, nominal)])))
    for pert, rows in table.items():
        print(f"**{pert}**\n")
        print("| run | return at nominal | grid average | large third | smallest value of the grid | episodes/point |")
        print("|---|---|---|---|---|---|")
        for label, nom, avg, large, first, n in rows:
            print(f"| {label} | {nom:.1f} | {avg:.1f} | {large:.1f} | {first:.1f} | {n} |")
        print()


if __name__ == "__main__":
    main()
