"""The robust-planning goal table from ``results/<env>/results.csv``: per method, the mean over seeds of
the per-seed mean return at nominal, over the whole grid, and over the large perturbations.

Usage: ``python experiments/goals.py <env> [<env> ...]`` (prints Markdown).

Large perturbations (fixed before any run; experiments/report.py holds the definition the report uses): Pendulum lengths +60 %…+100 %;
Cartpole force +200/+250/+300 % and gravity -100/+75/+100 %; Reacher stiffness 80–100;
Pendulum random action e >= 0.6.
"""

from __future__ import annotations

import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from report import LARGE_PAPER_TEXT  # noqa: E402
from torchrl_dr.eval.stats import mean_se, method_sort_key  # noqa: E402

NOMINAL = {"length": 0.0, "force_mag": 0.0, "gravity": 0.0, "random_action": 0.0,
           "stiffness_springref50": 0.0, "stiffness_springref100": 0.0}
LARGE = LARGE_PAPER_TEXT


def table(env: str) -> str:
    with open(Path("results") / env / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    per = defaultdict(list)
    for r in rows:
        per[(r["perturbation"], r["method"], r["seed"], float(r["value"]))].append(float(r["return"]))
    seed_mean = {k: math.fsum(v) / len(v) for k, v in per.items()}
    out = [f"### {env}", "", "| perturbation | method | seeds | nominal | grid average | large |", "|---|---|---|---|---|---|"]
    for pert in sorted({k[0] for k in seed_mean}):
        for method in sorted({k[1] for k in seed_mean if k[0] == pert}, key=method_sort_key):
            seeds = sorted({k[2] for k in seed_mean if k[:2] == (pert, method)})
            cells = []
            for pick in (lambda v: v == NOMINAL.get(pert), lambda v: True, lambda v: v in LARGE.get(pert, ())):
                xs = []
                for s in seeds:
                    vals = [m for (p, mm, ss, v), m in seed_mean.items() if (p, mm, ss) == (pert, method, s) and pick(v)]
                    if vals:
                        xs.append(math.fsum(vals) / len(vals))
                if xs:
                    mu, se = mean_se(xs, single=float("nan"))
                    cells.append(f"{mu:.1f}" + ("" if math.isnan(se) else f" ± {se:.1f}"))
                else:
                    cells.append("-")
            out.append(f"| {pert} | {method} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    print("\n".join(table(env) for env in sys.argv[1:]))
