"""Lemma 1 checked empirically: measured sup-norm model error vs the bound's shape.

For each system and strategy (MVR, random queries) the GP is grown query by query and, at each
n of a grid, the sup-norm error max_x ||mu_n(x) - f(x)||_2 of the normalised-delta model (the
function the GP learns, Lemma 1's f) is measured on 10^4 held-out uniform (s, a). Overlaid:

* the bound's shape B(n) = beta_n d sqrt(Gamma_{nd} / n) (Lemma 1 without its constants), with
  beta_n(delta) from the paper's lemma and Gamma_{nd} greedy over a uniform pool; plotted
  scaled to the MVR error at the first n (shape only) and reported unscaled;
The n grids and the held-out points are those of ``benchmarks/model_error.py``; unlike it, the
error here is the per-point Euclidean norm over outputs, the norm Lemma 1 bounds.

* the intermediate, computable step of its proof, sqrt(d) max_x ||sigma_n(x)||_2 (times
  beta_n it bounds the error), and the empirical beta that step needs:
  max error / (sqrt(d) max ||sigma_n||).

Writes a CSV and a PNG and prints one JSON object.

    python benchmarks/lemma1_bound.py --envs pendulum cartpole --out-dir runs/lemma1
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time

import torch

from torchrl_dr.collectors.mvr import MVRCollector
from torchrl_dr.envs import make_simulator
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.theory import PAPER_SETTINGS, InformationGainEstimate, beta_n, paper_kernels, uniform_pool
from torchrl_dr.loggers import library_logs_to_stderr

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from model_error import GRIDS, held_out  # noqa: E402  (the GP model-error benchmark: same n grids, same held-out set)


def measure(name: str, strategy: str, grid: list[int], test: int, seed: int) -> list[dict]:
    sim = make_simulator(name)
    gp = GPDynamicsModel.from_simulator(sim)
    s, a, f = held_out(name, test, seed)
    s, a, f = s.double(), a.double(), f.double()
    x = gp.normalize_input(s, a)
    y = gp.normalize_delta(s, f)  # Lemma 1's f: the normalised delta the GP learns
    coll = MVRCollector(sim, gp, max(grid), strategy=strategy, seed=seed, progress=False)
    t0 = time.perf_counter()
    coll.run()
    seconds = time.perf_counter() - t0
    data = coll.transitions  # the first n of a budget-N run are what an n-budget run queries
    rows = []
    for n in sorted(grid):
        model = GPDynamicsModel.from_simulator(sim)
        model.add_transitions(data["observation"][:n], data["action"][:n], data["next", "observation"][:n])
        mean, var = model.posterior(x)
        err = (mean - y).norm(dim=-1)
        rows.append(dict(env=name, strategy=strategy, n=n, sup_error=float(err.max()), rmse=float(err.pow(2).mean().sqrt()),
                         max_sigma=float(var.sum(-1).sqrt().max()), collect_seconds=seconds))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["pendulum", "cartpole"], choices=list(GRIDS))
    p.add_argument("--test-points", type=int, default=10_000)
    p.add_argument("--delta", type=float, default=0.05)
    p.add_argument("--B", type=float, default=1.0)
    p.add_argument("--pool-size", type=int, default=512)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", default="runs/lemma1")
    args = p.parse_args()
    os.makedirs(args.out_dir, exist_ok=True)

    rows = []
    for name in args.envs:
        st = PAPER_SETTINGS[name]
        d, lam = st.state_dim, st.noise_std**2
        grid = GRIDS[name]
        est = InformationGainEstimate(paper_kernels(st), uniform_pool(args.pool_size, st.input_dim,
                                      torch.Generator().manual_seed(args.seed)), lam, max_greedy=max(grid) * d)
        for strategy in ("mvr", "random"):
            for r in measure(name, strategy, grid, args.test_points, args.seed):
                b = beta_n(r["n"], args.delta, args.B, st.noise_std, lam, st.input_dim, d)
                gam = est(r["n"] * d)
                r.update(beta_n=b, gamma_nd=gam, bound_shape=b * d * math.sqrt(gam / r["n"]),
                         proof_step=math.sqrt(d) * r["max_sigma"],
                         empirical_beta=r["sup_error"] / (math.sqrt(d) * r["max_sigma"]))
                rows.append(r)

    path = os.path.join(args.out_dir, "lemma1_bound.csv")
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.envs), figsize=(5 * len(args.envs), 4), squeeze=False)
    for ax, name in zip(axes[0], args.envs):
        for strategy, style in (("mvr", "o-"), ("random", "s--")):
            rs = [r for r in rows if r["env"] == name and r["strategy"] == strategy]
            ax.loglog([r["n"] for r in rs], [r["sup_error"] for r in rs], style, label=f"sup error ({strategy})")
        rs = [r for r in rows if r["env"] == name and r["strategy"] == "mvr"]
        scale = rs[0]["sup_error"] / rs[0]["bound_shape"]
        ax.loglog([r["n"] for r in rs], [scale * r["bound_shape"] for r in rs], "k:",
                  label=r"$\beta_n d \sqrt{\Gamma_{nd}/n}$ (scaled)")
        ax.loglog([r["n"] for r in rs], [r["proof_step"] for r in rs], "g-.", label=r"$\sqrt{d}\max\|\sigma_n\|$ (MVR)")
        ax.set_title(name)
        ax.set_xlabel("n (simulator queries)")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel(r"$\max_x \|\mu_n(x) - f(x)\|_2$ (normalised)")
    fig.tight_layout()
    png = os.path.join(args.out_dir, "lemma1_bound.png")
    fig.savefig(png, dpi=120)

    summary = {f"{r['env']}/{r['strategy']}/n={r['n']}": {k: round(r[k], 5) for k in
               ("sup_error", "rmse", "max_sigma", "bound_shape", "empirical_beta")} for r in rows}
    print(json.dumps({"csv": path, "png": png, "points": summary}))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
