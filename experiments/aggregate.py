"""The aggregated tables of ``results/<env>/`` and the summary built from them (on ``eval/stats``).

``results/<env>/`` holds, for all seeds and all runs of that env together:

* ``results.csv``: every evaluation episode (``seed`` column; the schema of a run's own
  ``results.csv``), from which ``report.md`` and the plots are built by
  :func:`torchrl_dr.eval.report.make_report` (mean ± s.e. over all episodes of all seeds);
* ``timings.csv``: one row per stage of every run's ``timings.json`` (columns :data:`TIMING_COLUMNS`;
  ``run`` is the run name, ``outputs/<run>/seed_<seed>/``);
* ``summary.md``: per perturbation value the mean over seeds of the per-seed mean return ± the
  standard error across seeds (:func:`torchrl_dr.eval.stats.mean_se`), the per-method average over
  the grid, the true-simulator queries per method and the wall time of every stage (mean and max
  over the runs in ``timings.csv``).

The raw per-seed files are in ``results/archive/<env>.tar.xz`` (``experiments/archive.py``).
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

from torchrl_dr.eval.harness import PAPER_TEXT
from torchrl_dr.eval.report import make_report
from torchrl_dr.eval.stats import mean_se, sort_methods

TIMING_COLUMNS = ["run", "seed", "stage", "wall_s", "cpu_s", "updates", "queries", "skipped"]
TOTAL = "TOTAL (run wall)"


def read_csv(path: Path) -> list[dict]:
    """The rows of a CSV; results rows written before the ``protocol`` column read as ``paper_text``."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    if "episode" in (reader.fieldnames or []) and "protocol" not in (reader.fieldnames or []):
        for r in rows:
            r["protocol"] = PAPER_TEXT
    return rows


def row_key(r: dict) -> tuple[str, str, str]:
    """(method, seed, protocol): the rows one run's evaluation of one method replaces."""
    return r["method"], r["seed"], r.get("protocol") or PAPER_TEXT


def write_csv(path: Path, rows: list[dict], columns: list[str] | None = None) -> None:
    columns = columns or list(rows[0].keys())
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, columns)
        w.writeheader()
        w.writerows(rows)


def timing_rows(run_dir: Path, run: str, seed: str) -> list[dict]:
    """The rows of ``timings.csv`` for one run directory's ``timings.json``."""
    t = json.loads((run_dir / "timings.json").read_text())
    rows = [{"run": run, "seed": seed, "stage": e["stage"] if e["stage"] != "dataset_" else e["artefact"],
             "wall_s": repr(float(e["wall_s"])), "cpu_s": repr(float(e.get("cpu_s", float("nan")))),
             "updates": "" if e.get("updates") is None else str(e["updates"]),
             "queries": str(e.get("queries", 0)), "skipped": str(bool(e["skipped"]))} for e in t["stages"]]
    rows.append({"run": run, "seed": seed, "stage": TOTAL, "wall_s": repr(float(t["total_wall_s"])),
                 "cpu_s": repr(float(t.get("total_cpu_s", float("nan")))), "updates": "", "queries": "",
                 "skipped": "False"})
    return rows


def timings_by_stage(rows: list[dict]) -> dict[str, list[tuple]]:
    """stage -> [(wall_s, cpu_s, updates, queries, skipped)] in the order of ``rows``."""
    out: dict[str, list[tuple]] = defaultdict(list)
    for r in rows:
        out[r["stage"]].append((float(r["wall_s"]), float(r["cpu_s"]), int(r["updates"]) if r["updates"] else None,
                                int(r["queries"]) if r["queries"] else None, r["skipped"] == "True"))
    return out


def replace_rows(old: list[dict], new: list[dict], key) -> list[dict]:
    """``old`` without the rows whose ``key`` a row of ``new`` has, then ``new``."""
    replaced = {key(r) for r in new}
    return [r for r in old if key(r) not in replaced] + new


def _mean(xs: list[float]) -> float:
    return mean_se(xs)[0]


def summary_text(env: str, rows: list[dict], timing: list[dict]) -> str:
    """summary.md of ``results/<env>/`` from its aggregated results and timings rows."""
    seeds = [f"seed_{s}" for s in sorted({r["seed"] for r in rows})]
    per = defaultdict(list)
    for r in rows:
        per[(r["perturbation"], float(r["value"]), r["method"], r["seed"])].append(float(r["return"]))
    seed_mean = {k: _mean(v) for k, v in per.items()}
    perts = sorted({k[0] for k in seed_mean})
    methods = sort_methods(k[2] for k in seed_mean)
    all_seeds = sorted({k[3] for k in seed_mean})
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
                xs = [seed_mean[(p, v, m, s)] for s in all_seeds if (p, v, m, s) in seed_mean]
                if xs:
                    mu, se = mean_se(xs, single=float("nan"))
                    grid[m].append(mu)
                    cells.append(f"{mu:.1f} ± {se:.1f}")
                else:
                    cells.append("-")
            lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
        lines.append("| **grid average** | " + " | ".join(
            f"**{_mean(grid[m]):.1f}**" if grid[m] else "-" for m in methods) + " |")
        lines.append("")
    q = {}
    for r in rows:
        q.setdefault(r["method"], set()).add((int(r["queries"]), float(r["queries_per_step"] or 0)))
    lines += ["## True-simulator queries per method (from results.csv)", "",
              "| method | queries (training + data) | planning queries per step |", "|---|---|---|"]
    for m in methods:
        qs = sorted(q[m])
        lines.append(f"| {m} | {', '.join(str(a) for a, _ in qs[:1])}{' … ' + str(qs[-1][0]) if len(qs) > 1 else ''} | {qs[0][1]:g} |")
    lines += ["", "## Stage wall time (s) on the 2-core machine", "",
              "| stage | wall mean | wall max | CPU mean | updates | queries | seeds |", "|---|---|---|---|---|---|---|"]
    for st, es in timings_by_stage(timing).items():
        walls = [e[0] for e in es]
        cpus = [e[1] for e in es]
        lines.append(f"| {st} | {_mean(walls):.0f} | {max(walls):.0f} | {_mean(cpus):.0f} | "
                     f"{es[0][2] if es[0][2] is not None else '-'} | {es[0][3] if es[0][3] is not None else '-'} | {len(es)} |")
    return "\n".join(lines) + "\n"


def summarise(env: str, dst: Path, rows: list[dict], timing: list[dict], echo: bool = True) -> str:
    """Writes results.csv, timings.csv, report.md + plots and summary.md of ``dst`` (``results/<env>``)."""
    if not rows:
        raise ValueError(f"{dst}: no result rows to summarise")
    dst.mkdir(parents=True, exist_ok=True)
    write_csv(dst / "results.csv", rows)
    write_csv(dst / "timings.csv", timing, TIMING_COLUMNS)
    make_report(dst / "results.csv", dst, plots=True, echo=False)
    text = summary_text(env, rows, timing)
    (dst / "summary.md").write_text(text)
    if echo:
        print(text, end="")
    return text


def finished_runs(name: str, outputs: Path = Path("outputs")) -> list[Path]:
    """``outputs/<name>/seed_<k>/`` that hold a ``results.csv`` (finished), sorted by seed."""
    runs = [r for r in (outputs / name).glob("seed_*") if (r / "results.csv").exists()]
    return sorted(runs, key=lambda r: int(r.name[len("seed_"):]) if r.name[5:].isdigit() else r.name)


#: the run files archived per merged run (``<env>/seed_<k>/<run>/``) and per collected seed (``<env>/seed_<k>/``)
RUN_FILES = ("results.csv", "report.md", "config.yaml", "timings.json")


def run_files(run: Path, hydra: bool = False) -> dict[str, bytes]:
    """The files of one run directory worth keeping (no datasets, checkpoints or plots)."""
    out = {f: (run / f).read_bytes() for f in RUN_FILES if (run / f).exists()}
    if hydra:
        for f in ("config.yaml", "overrides.yaml"):
            if (run / ".hydra" / f).exists():
                out[f"hydra_{f}"] = (run / ".hydra" / f).read_bytes()
    return out
