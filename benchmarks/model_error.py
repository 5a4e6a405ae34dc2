"""Model error of μ_n vs the true dynamics f as n grows, MVR vs uniform random queries, per system.

For every system, strategy (``mvr``, ``random``) and seed, an :class:`MVRCollector` runs to the
largest n of the grid; at every grid n the GP mean μ_n is compared with the noise-free simulator f on
``--test-points`` held-out (s, a) drawn uniformly in the state-action box (the box the GP normalises
with). Errors are in normalised delta units, e = (μ_n(s, a) - f(s, a)) / half-width of each state's
box (angles wrapped), so outputs are comparable: ``sup`` = max over points and outputs of |e|,
``rmse`` = √(mean over points and outputs of e²).

Writes ``<out>/model_error.csv`` (system, strategy, seed, n, sup, rmse) and ``<out>/model_error.png``
and prints one JSON object: per system the errors by n (mean over seeds) and ``crossover``, the
smallest grid n from which MVR's error stays below random's (None if it never does), per metric.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time

import torch

from torchrl_dr.collectors import MVRCollector
from torchrl_dr.envs import make_simulator
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.loggers import library_logs_to_stderr

GRIDS = {
    "pendulum": [5, 10, 20, 30, 40, 60, 80, 100],
    "cartpole": [10, 25, 50, 75, 100, 150, 200],
    "reacher": [50, 100, 250, 500, 1000, 1500, 2000],
}


def held_out(name: str, num: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(s, a, f(s, a)) for ``num`` uniform points of the box (a separate, noise-free simulator)."""
    sim = make_simulator(name)
    g = torch.Generator().manual_seed(10_000 + seed)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    s = lo + (hi - lo) * torch.rand(num, sim.state_dim, generator=g)
    a = alo + (ahi - alo) * torch.rand(num, sim.action_dim, generator=g)
    return s, a, sim.query(s, a)


def errors(model: GPDynamicsModel, s: torch.Tensor, a: torch.Tensor, f: torch.Tensor) -> tuple[float, float]:
    """(sup, rmse) of μ_n - f in normalised delta units."""
    pred, _ = model.predict(s.double(), a.double(), return_std=False)
    e = model.normalize_delta(f.double(), pred)  # (μ - f) / half-width, angles wrapped
    return float(e.abs().max()), float(e.pow(2).mean().sqrt())


def crossover(ns: list[int], mvr: list[float], rnd: list[float]) -> int | None:
    """Smallest n of the grid from which MVR's error stays strictly below random's."""
    for i, n in enumerate(ns):
        if all(m < r for m, r in zip(mvr[i:], rnd[i:], strict=True)):
            return n
    return None


def run_system(name: str, grid: list[int], seeds: list[int], num_test: int, candidates: int,
               rows: list[dict]) -> dict:
    out: dict = {"n": grid}
    for strategy in ("mvr", "random"):
        per_seed = []
        for seed in seeds:
            s, a, f = held_out(name, num_test, seed)
            sim = make_simulator(name)
            model = GPDynamicsModel.from_simulator(sim)
            col = MVRCollector(sim, model, max(grid), strategy=strategy, num_candidates=candidates, seed=seed,
                               progress=False)
            t0 = time.perf_counter()
            res = []
            for _ in col:
                if col.num_queries in grid:
                    sup, rmse = errors(col.sync_model(), s, a, f)
                    res.append((sup, rmse))
                    rows.append({"system": name, "strategy": strategy, "seed": seed, "n": col.num_queries,
                                 "sup": sup, "rmse": rmse})
            per_seed.append(res)
            out.setdefault("seconds", {})[f"{strategy}_seed{seed}"] = round(time.perf_counter() - t0, 1)
        for k, metric in enumerate(("sup", "rmse")):
            out[f"{strategy}_{metric}"] = [
                round(sum(r[i][k] for r in per_seed) / len(per_seed), 5) for i in range(len(grid))
            ]
    out["crossover"] = {m: crossover(grid, out[f"mvr_{m}"], out[f"random_{m}"]) for m in ("sup", "rmse")}
    return out


def plot(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    systems = list(results)
    fig, axes = plt.subplots(len(systems), 2, figsize=(9, 3.2 * len(systems)), squeeze=False)
    for row, name in enumerate(systems):
        r = results[name]
        for col, metric in enumerate(("sup", "rmse")):
            ax = axes[row][col]
            for strategy, style in (("mvr", "o-"), ("random", "s--")):
                ax.plot(r["n"], r[f"{strategy}_{metric}"], style, label=strategy)
            cross = r["crossover"][metric]
            if cross is not None:
                ax.axvline(cross, color="grey", lw=0.8, ls=":")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xticks(r["n"])
            ax.xaxis.set_major_formatter(ticker.ScalarFormatter())
            ax.xaxis.set_minor_formatter(ticker.NullFormatter())
            ax.tick_params(axis="x", labelsize=7)
            ax.set_xlabel("n (simulator queries)")
            ax.set_ylabel(f"{metric} |μ_n - f| (normalised)")
            ax.set_title(f"{name}: {metric}")
            ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", nargs="+", default=list(GRIDS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--test-points", type=int, default=10_000)
    parser.add_argument("--candidates", type=int, default=4096)
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--max-n", type=int, default=None, help="truncate the grids (quick runs)")
    args = parser.parse_args()
    for name in args.systems:
        if name not in GRIDS:
            raise ValueError(f"unknown system {name!r}, expected one of {sorted(GRIDS)}")
    os.makedirs(args.out, exist_ok=True)
    rows: list[dict] = []
    results = {}
    for name in args.systems:
        grid = [n for n in GRIDS[name] if args.max_n is None or n <= args.max_n]
        results[name] = run_system(name, grid, args.seeds, args.test_points, args.candidates, rows)
    csv_path = os.path.join(args.out, "model_error.csv")
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["system", "strategy", "seed", "n", "sup", "rmse"])
        writer.writeheader()
        writer.writerows(rows)
    png_path = os.path.join(args.out, "model_error.png")
    plot(results, png_path)
    print(json.dumps({"results": results, "csv": csv_path, "png": png_path, "seeds": args.seeds,
                      "test_points": args.test_points, "load_avg_1min": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
