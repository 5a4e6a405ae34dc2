"""Paired comparison of two methods evaluated on the same seeds (same GP, same episodes).

Usage: ``python experiments/paired.py <source> [<source> ...] <method A> <method B>``, each source a
results.csv or a run directory ``outputs/<run name>`` (its ``seed_*/results.csv``); rows of all
sources are pooled (e.g. A from one run, B from another run on the same seeds).

For each seed holding both methods, the per-seed mean return at nominal, over the whole grid and
over the large perturbations (the definitions of :mod:`goals`) is computed for A and B; the table
gives A, B and the paired difference A - B as mean ± s.e. across seeds, and how many seeds A wins.
Paired, because both methods of a seed share its GP model and its evaluation episodes.
"""

from __future__ import annotations

import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from goals import LARGE, NOMINAL  # noqa: E402

from torchrl_dr.eval.stats import mean_se  # noqa: E402


def read_rows(source: Path) -> list[dict]:
    """Rows of one results.csv, or of every ``seed_*/results.csv`` under a run directory."""
    files = [source] if source.is_file() else sorted(source.glob("seed_*/results.csv"))
    if not files:
        raise SystemExit(f"{source}: no results.csv (expected a file or a run directory with seed_*/results.csv)")
    rows: list[dict] = []
    for f in files:
        with open(f, newline="") as fh:
            rows += list(csv.DictReader(fh))
    return rows


def per_seed(rows: list[dict], method: str) -> dict[tuple[str, str], dict[str, float]]:
    """(perturbation, seed) -> {"nominal", "grid", "large"} per-seed means of ``method``."""
    eps = defaultdict(list)
    for r in rows:
        if r["method"] == method:
            eps[(r["perturbation"], r["seed"], float(r["value"]))].append(float(r["return"]))
    out: dict[tuple[str, str], dict[str, float]] = {}
    for pert, seed in sorted({(p, s) for p, s, _ in eps}):
        point = {v: math.fsum(x) / len(x) for (p, s, v), x in eps.items() if (p, s) == (pert, seed)}
        large = [m for v, m in point.items() if v in LARGE.get(pert, ())]
        out[(pert, seed)] = {"nominal": point.get(NOMINAL.get(pert), math.nan),
                             "grid": math.fsum(point.values()) / len(point),
                             "large": math.fsum(large) / len(large) if large else math.nan}
    return out


def table(rows: list[dict], a: str, b: str) -> str:
    """The Markdown table of the paired comparison (one block per perturbation)."""
    sa, sb = per_seed(rows, a), per_seed(rows, b)
    common = sorted(set(sa) & set(sb))
    if not common:
        raise SystemExit(f"no seed holds both {a!r} and {b!r}")
    out = ["| perturbation | seeds | column | " + f"{a} | {b} | {a} − {b} | seeds {a} wins |", "|---|---|---|---|---|---|---|"]
    for pert in sorted({p for p, _ in common}):
        keys = [k for k in common if k[0] == pert]
        for col in ("nominal", "grid", "large"):
            xa, xb = [sa[k][col] for k in keys], [sb[k][col] for k in keys]
            if any(math.isnan(x) for x in xa + xb):
                continue
            cells = [mean_se(x, single=math.nan) for x in (xa, xb, [p - q for p, q in zip(xa, xb)])]
            wins = sum(p > q for p, q in zip(xa, xb))
            out.append(f"| {pert} | {len(keys)} | {col} | " + " | ".join(f"{m:.1f} ± {s:.1f}" for m, s in cells)
                       + f" | {wins}/{len(keys)} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    print(table([r for src in sys.argv[1:-2] for r in read_rows(Path(src))], sys.argv[-2], sys.argv[-1]))
