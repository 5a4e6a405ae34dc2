"""Numbers for the paper's claims from one or more results.csv files (Markdown to stdout).

Usage: python experiments/claims.py results/<env>/results.csv [more.csv ...]

Per (env, perturbation): each method's mean return (mean over seeds of the per-seed mean) at the
nominal value, averaged over the whole grid, and averaged over the "large" third of the grid
(the values farthest from nominal); the queries per method; and head-to-head counts
(MVR+RFQI vs MVR+FQI, vs SAC/MPC; FQI variants vs SAC/MPC): at how many grid values the first has
the higher mean return. Means are :func:`torchrl_dr.eval.stats.mean_se`'s.
"""
from __future__ import annotations

import csv
import sys
from collections import defaultdict

from torchrl_dr.eval.stats import mean_se, sort_methods


def _mean(xs) -> float:
    return mean_se(list(xs))[0]


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        raise SystemExit(__doc__)
    rows = []
    for p in argv:
        with open(p) as fh:
            rows += list(csv.DictReader(fh))
    per = defaultdict(list)
    queries = {}
    for r in rows:
        per[(r["env"], r["perturbation"], float(r["value"]), r["method"], r["seed"])].append(float(r["return"]))
        queries[(r["env"], r["method"])] = (int(r["queries"]), float(r["queries_per_step"] or 0))
    sm = defaultdict(list)  # (env, pert, value, method) -> per-seed means
    for (e, p, v, m, s), xs in per.items():
        sm[(e, p, v, m)].append(_mean(xs))
    mean = {k: _mean(v) for k, v in sm.items()}
    nseeds = {k: len(v) for k, v in sm.items()}
    for env, pert in sorted({(k[0], k[1]) for k in mean}):
        values = sorted({k[2] for k in mean if k[:2] == (env, pert)})
        methods = sort_methods(k[3] for k in mean if k[:2] == (env, pert))
        nominal = 0.0 if 0.0 in values else values[0]
        far = sorted(values, key=lambda v: abs(v - nominal))[-max(1, len(values) // 3):]
        print(f"### {env} / {pert} ({max(nseeds[(env, pert, values[0], m)] for m in methods)} seed(s))\n")
        print("| method | queries | return at nominal | grid average | average over the largest perturbations " + f"({', '.join(f'{v:g}' for v in sorted(far))}) |")
        print("|---|---|---|---|---|")
        for m in methods:
            q, qs = queries[(env, m)]
            qtxt = f"{q:,}" + (f" + {qs:g}/step" if qs else "")
            g = [mean[(env, pert, v, m)] for v in values]
            f_ = [mean[(env, pert, v, m)] for v in far]
            print(f"| {m} | {qtxt} | {mean[(env, pert, nominal, m)]:.1f} | {_mean(g):.1f} | {_mean(f_):.1f} |")
        online = "SAC" if "SAC" in methods else "MPC"
        pairs = [("MVR+RFQI", "MVR+FQI"), ("MVR+RFQI", online), ("MVR+RFQI", "RFQI"), ("RFQI", "FQI"),
                 ("MVR+FQI", online), ("FQI", online)]
        print("\n| comparison | values where the first is higher | of those in the large-perturbation third |")
        print("|---|---|---|")
        for a, b in pairs:
            if a not in methods or b not in methods:
                continue
            w = sum(mean[(env, pert, v, a)] > mean[(env, pert, v, b)] for v in values)
            wf = sum(mean[(env, pert, v, a)] > mean[(env, pert, v, b)] for v in far)
            print(f"| {a} > {b} | {w}/{len(values)} | {wf}/{len(far)} |")
        print()


if __name__ == "__main__":
    main()
