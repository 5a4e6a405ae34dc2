"""Copies finished runs from outputs/<name>/seed_<k>/ into results/<env>/ and summarises them.

Usage: python results/collect.py <run name, e.g. pendulum_r> <results subdir, e.g. pendulum>

Per seed (results/<env>/seed_<k>/): results.csv, report.md (Table 2 + returns), plots, the
resolved config (config.yaml as the runner dumped it, and hydra's .hydra/config.yaml and
overrides.yaml) and timings.json. No datasets or checkpoints.

For all seeds together (results/<env>/): results.csv (all episodes of all seeds), report.md +
plots built from it by ``torchrl_dr.eval.report.make_report`` (mean ± s.e. over all episodes
of all seeds), and summary.md: per perturbation value the mean over seeds of the per-seed mean
return ± the standard error across seeds, the per-method average over the whole perturbation
grid, and the wall time of every stage (mean and max over seeds, from timings.json).
"""
from __future__ import annotations

import csv
import json
import shutil
import sys
from collections import defaultdict
from pathlib import Path

from torchrl_dr.eval.report import make_report
from torchrl_dr.eval.stats import mean_se, sort_methods


def main():
    name, env = sys.argv[1], sys.argv[2]
    src = Path("outputs") / name
    dst = Path("results") / env
    dst.mkdir(parents=True, exist_ok=True)
    seeds = []
    all_rows = []
    timings = defaultdict(list)
    for run in sorted(src.glob("seed_*")):
        if not (run / "results.csv").exists():
            continue
        k = run.name
        seeds.append(k)
        out = dst / k
        out.mkdir(exist_ok=True)
        for f in ["results.csv", "report.md", "config.yaml", "timings.json", *[p.name for p in run.glob("*.png")]]:
            shutil.copyfile(run / f, out / f)
        for f in ("config.yaml", "overrides.yaml"):
            if (run / ".hydra" / f).exists():
                shutil.copyfile(run / ".hydra" / f, out / f"hydra_{f}")
        with open(run / "results.csv") as fh:
            all_rows += list(csv.DictReader(fh))
        read_timings(run, timings)
    if not all_rows:
        raise SystemExit(f"no finished run under {src}")
    summarise(env, dst, all_rows, seeds, timings)


def read_timings(run: Path, timings: dict) -> None:
    """Adds the stage timings of one run directory's timings.json to ``timings``."""
    t = json.loads((run / "timings.json").read_text())
    for e in t["stages"]:
        timings[e["stage"] if e["stage"] != "dataset_" else e["artefact"]].append(
            (e["wall_s"], e.get("cpu_s", float("nan")), e.get("updates"), e.get("queries", 0), e["skipped"]))
    timings["TOTAL (run wall)"].append((t["total_wall_s"], t.get("total_cpu_s", float("nan")), None, None, False))


def summarise(env: str, dst: Path, all_rows: list, seeds: list, timings: dict) -> None:
    """Writes results.csv (all rows), report.md + plots and summary.md into ``dst``."""
    cols = list(all_rows[0].keys())
    with open(dst / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        w.writerows(all_rows)
    make_report(dst / "results.csv", dst, plots=True, echo=False)

    # per-seed means, then mean +- s.e. across seeds
    per = defaultdict(list)
    for r in all_rows:
        per[(r["perturbation"], float(r["value"]), r["method"], r["seed"])].append(float(r["return"]))
    seed_mean = {k: sum(v) / len(v) for k, v in per.items()}
    perts = sorted({k[0] for k in seed_mean})
    methods = sort_methods(k[2] for k in seed_mean)
    lines = [f"# {env}: {len(seeds)} seed(s) ({', '.join(seeds)})", "",
             "Mean over seeds of the per-seed mean return (each seed: the episodes of results.csv) "
             "± standard error across seeds (nan with one seed).", ""]
    for p in perts:
        values = sorted({k[1] for k in seed_mean if k[0] == p})
        lines += [f"## {p}", "", f"| {p} | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
        grid = defaultdict(list)
        for v in values:
            cells = []
            for m in methods:
                xs = [seed_mean[(p, v, m, s)] for s in sorted({k[3] for k in seed_mean}) if (p, v, m, s) in seed_mean]
                if xs:
                    mu, se = mean_se(xs, single=float("nan"))
                    grid[m].append(mu)
                    cells.append(f"{mu:.1f} ± {se:.1f}")
                else:
                    cells.append("-")
            lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
        lines.append("| **grid average** | " + " | ".join(
            f"**{sum(grid[m]) / len(grid[m]):.1f}**" if grid[m] else "-" for m in methods) + " |")
        lines.append("")
    q = {}
    for r in all_rows:
        q.setdefault(r["method"], set()).add((int(r["queries"]), float(r["queries_per_step"] or 0)))
    lines += ["## True-simulator queries per method (from results.csv)", "",
              "| method | queries (training + data) | planning queries per step |", "|---|---|---|"]
    for m in methods:
        qs = sorted(q[m])
        lines.append(f"| {m} | {', '.join(str(a) for a, _ in qs[:1])}{' … ' + str(qs[-1][0]) if len(qs) > 1 else ''} | {qs[0][1]:g} |")
    lines += ["", "## Stage wall time (s) on the 2-core machine", "",
              "| stage | wall mean | wall max | CPU mean | updates | queries | seeds |", "|---|---|---|---|---|---|---|"]
    for st, es in timings.items():
        walls = [e[0] for e in es]
        cpus = [e[1] for e in es]
        lines.append(f"| {st} | {sum(walls) / len(walls):.0f} | {max(walls):.0f} | {sum(cpus) / len(cpus):.0f} | "
                     f"{es[0][2] if es[0][2] is not None else '-'} | {es[0][3] if es[0][3] is not None else '-'} | {len(es)} |")
    (dst / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
