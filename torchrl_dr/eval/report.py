"""Plots and tables of the paper's experiments, computed from ``results.csv`` alone.

* One PNG per (env, perturbation): mean episode return +- standard error (s.e. = sample std /
  sqrt(episodes)) against the perturbation value, one line per method (Figure 1 and the
  appendix figures); the zero-action reference is a dashed line.
* Table 2: true-simulator interactions per method and env, as Markdown (planning methods show
  their per-step cost as the paper does, "2250/step").
* A results table per (env, perturbation): mean +- s.e. per value and method.

Usage: ``python -m torchrl_dr.eval.report <run_dir or results.csv>``.
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_dr.eval.results import read_results
from torchrl_dr.eval.stats import mean_se, method_order, method_sort_key

__all__ = ["aggregate", "queries_table", "results_tables", "plot_results", "make_report", "METHOD_ORDER"]

#: column order of the paper's Table 2 (a view of :func:`torchrl_dr.registry.method_order`).
METHOD_ORDER: tuple[str, ...] = tuple(method_order())

_method_key = method_sort_key


def aggregate(rows: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str, str], list[tuple[float, float, float, int]]]:
    """Mean and standard error of the return per point.

    Args:
        rows: episode rows of ``results.csv``.

    Returns:
        ``(env, perturbation, method) -> [(value, mean, se, n), ...]`` sorted by value; ``se`` is
        the sample standard deviation over sqrt(n) (0 when n = 1).
    """
    groups: dict[tuple[str, str, str, float], list[float]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["perturbation"], r["method"], float(r["value"]))].append(float(r["return"]))
    out: dict[tuple[str, str, str], list[tuple[float, float, float, int]]] = defaultdict(list)
    for (env, pert, method, value), rets in groups.items():
        mean, se = mean_se(rets, single=0.0)
        out[(env, pert, method)].append((value, mean, se, len(rets)))
    for v in out.values():
        v.sort()
    return dict(out)


def _fmt_count(n: float) -> str:
    if n == 0:
        return "0"
    exp = math.floor(math.log10(abs(n)))
    mant = n / 10**exp
    if exp >= 4 and abs(mant - round(mant)) < 1e-9:
        m = int(round(mant))
        return f"10^{exp}" if m == 1 else f"{m}·10^{exp}"
    return f"{int(round(n)):,}" if float(n).is_integer() else f"{n:,.1f}"


def queries_table(rows: Iterable[Mapping[str, Any]]) -> str:
    """Table 2: true-simulator interactions per method (columns) and env (rows), Markdown.

    A method's cell is its training/data queries; for a method that also queries the simulator
    while acting (MPC), the per-step planning cost is shown as ``<q>/step`` followed by the total
    per episode (training queries included). A cell whose count differs between episodes
    shows the range.
    """
    cells: dict[tuple[str, str], set[tuple[int, float]]] = defaultdict(set)
    for r in rows:
        cells[(r["env"], r["method"])].add((int(r["queries"]), float(r.get("queries_per_step", 0.0))))
    envs = sorted({e for e, _ in cells})
    methods = sorted({m for _, m in cells}, key=_method_key)
    lines = ["| env | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for env in envs:
        row = []
        for m in methods:
            vals = cells.get((env, m))
            if not vals:
                row.append("-")
                continue
            per_step = max(p for _, p in vals)
            if per_step > 0:
                per_episode = sorted({q for q, _ in vals})
                row.append(f"{_fmt_count(per_step)}/step (" + ", ".join(_fmt_count(q) for q in per_episode) + " per episode)")
            else:
                qs = sorted({q for q, _ in vals})
                row.append(_fmt_count(qs[0]) if len(qs) == 1 else f"{_fmt_count(qs[0])}-{_fmt_count(qs[-1])}")
        lines.append(f"| {env} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def results_tables(rows: Iterable[Mapping[str, Any]]) -> str:
    """Mean return +- s.e. per (env, perturbation): values as rows, methods as columns (Markdown)."""
    agg = aggregate(rows)
    blocks = []
    for env, pert in sorted({(e, p) for e, p, _ in agg}):
        methods = sorted({m for e, p, m in agg if (e, p) == (env, pert)}, key=_method_key)
        values = sorted({v for m in methods for v, *_ in agg[(env, pert, m)]})
        lines = [f"**{env} / {pert}** (mean return ± s.e.)", "",
                 f"| {pert} | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
        for val in values:
            cells = []
            for m in methods:
                hit = [(mean, se) for v, mean, se, _ in agg[(env, pert, m)] if v == val]
                cells.append(f"{hit[0][0]:.1f} ± {hit[0][1]:.1f}" if hit else "-")
            lines.append(f"| {val:g} | " + " | ".join(cells) + " |")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def plot_results(rows: Sequence[Mapping[str, Any]], out_dir: Path | str) -> list[Path]:
    """Writes one PNG per (env, perturbation): mean return +- s.e. vs value, a line per method.

    Returns:
        The written paths (``plot_<env>_<perturbation>.png``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    agg = aggregate(rows)
    paths = []
    for env, pert in sorted({(e, p) for e, p, _ in agg}):
        fig, ax = plt.subplots(figsize=(5, 3.6))
        for m in sorted({m for e, p, m in agg if (e, p) == (env, pert)}, key=_method_key):
            pts = agg[(env, pert, m)]
            xs = [p[0] for p in pts]
            mean = [p[1] for p in pts]
            se = [p[2] for p in pts]
            if m == "zero-action":  # the do-nothing reference line
                ax.plot(xs, mean, ls="--", color="0.3", label=m)
                continue
            ax.plot(xs, mean, marker="o", ms=3, label=m)
            ax.fill_between(xs, [a - b for a, b in zip(mean, se)], [a + b for a, b in zip(mean, se)], alpha=0.2)
        n = max(p[3] for k, v in agg.items() if k[:2] == (env, pert) for p in v)
        ax.set_xlabel(pert)
        ax.set_ylabel(f"average return ({n} episodes)")
        ax.set_title(f"{env}: {pert}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / f"plot_{env}_{pert}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths


def make_report(results_csv: Path | str, out_dir: Path | str | None = None, plots: bool = True,
                echo: bool = True) -> str:
    """Builds the report from ``results.csv``: plots (PNG), Table 2 and results as Markdown.

    Args:
        results_csv: path of the CSV (or of a run directory holding ``results.csv``).
        out_dir: where to write ``report.md`` and the PNGs (default: the CSV's directory).
        plots: write the PNG plots.
        echo: print the Markdown.

    Returns:
        The Markdown text (also written to ``report.md``).
    """
    results_csv = Path(results_csv)
    if results_csv.is_dir():
        results_csv = results_csv / "results.csv"
    out_dir = Path(out_dir) if out_dir is not None else results_csv.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = read_results(results_csv)
    if not rows:
        raise ValueError(f"{results_csv} holds no result rows")
    text = "\n\n".join([
        "## Table 2: interactions with the nominal (true) simulator", queries_table(rows),
        "## Returns under perturbation", results_tables(rows),
    ])
    if plots:
        paths = plot_results(rows, out_dir)
        text += "\n\nPlots: " + ", ".join(p.name for p in paths)
    (out_dir / "report.md").write_text(text + "\n")
    if echo:
        print(text)
    return text


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: ``python -m torchrl_dr.eval.report RUN_DIR_OR_CSV [--no-plots]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", help="results.csv or the run directory holding it")
    parser.add_argument("--out", default=None, help="output directory (default: next to the CSV)")
    parser.add_argument("--no-plots", action="store_true")
    args = parser.parse_args(argv)
    make_report(args.results, args.out, plots=not args.no_plots)


if __name__ == "__main__":
    main()
