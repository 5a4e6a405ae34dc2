"""Model-based robust planning on the GP (no offline data) vs the MVR+RFQI pipeline.

One linear main: learn the Pendulum GP by MVR (60 queries), run robust fitted value iteration
directly on it (torchrl_dr.planners, K-sample KL duals over freshly sampled states),
evaluate it with the project's harness on the length sweep (same seeds as the pipeline's
evaluation), and, given the pipeline's run directory (``python -m torchrl_dr.run``), put the
MVR+RFQI / MVR+FQI rows and the pipeline's stage wall times beside it. Prints one JSON object.

    python -m torchrl_dr.run name=rfvi_vs_rfqi
    python examples/robust_planning_vs_rfqi.py --pipeline-dir outputs/rfvi_vs_rfqi/seed_0
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import defaultdict

import torch
from tensordict.nn import TensorDictModule

from torchrl_dr import (
    EvalMethod,
    GPDynamicsModel,
    GridValueFunction,
    MVRCollector,
    Perturbation,
    evaluate,
    make_simulator,
    planner_from_gp,
    read_results,
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pipeline-dir", default=None, help="run dir of python -m torchrl_dr.run (results.csv)")
    p.add_argument("--budget", type=int, default=60)
    p.add_argument("--divergence", default="kl", choices=["kl", "chi2", "tv"])
    p.add_argument("--rho", type=float, default=0.1)
    p.add_argument("--gamma", type=float, default=0.98)
    p.add_argument("--iterations", type=int, default=80)
    p.add_argument("--states", type=int, default=1000)
    p.add_argument("--grid", type=int, default=31)
    p.add_argument("--values", type=float, nargs="+", default=[-0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    sim = make_simulator("pendulum")
    gp = GPDynamicsModel.from_simulator(sim)
    t0 = time.perf_counter()
    MVRCollector(sim, gp, args.budget, seed=args.seed, progress=False).run()
    mvr_s = time.perf_counter() - t0
    lo, hi = sim.state_bounds
    planner = planner_from_gp(gp, sim, GridValueFunction(lo, hi, [args.grid, args.grid], periodic_dims=sim.angle_dims),
                              num_actions=11, gamma=args.gamma, divergence=args.divergence, rho=args.rho, num_samples=16)
    hist = planner.fit(args.iterations, args.states, torch.Generator().manual_seed(args.seed + 2))
    policy = TensorDictModule(planner.policy(seed=args.seed + 3), in_keys=["observation"], out_keys=["action"])
    t1 = time.perf_counter()
    rows = evaluate(sim, [EvalMethod("MVR+RFVI", policy, queries=args.budget)],
                    [Perturbation("length", "l", args.values)], episodes=args.episodes, seed=args.seed)
    eval_s = time.perf_counter() - t1

    table: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        table[r["method"]][f"{float(r['value']):g}"].append(float(r["return"]))
    out = {"env": "pendulum", "perturbation": "length", "episodes": args.episodes,
           "rfvi": {"divergence": args.divergence, "rho": args.rho, "gamma": args.gamma, "iterations": args.iterations,
                    "mvr_s": round(mvr_s, 2), "plan_s": round(hist.seconds, 1), "eval_s": round(eval_s, 1)}}
    if args.pipeline_dir:
        for r in read_results(os.path.join(args.pipeline_dir, "results.csv")):
            if r["perturbation"] == "length" and f"{float(r['value']):g}" in table["MVR+RFVI"]:
                table[r["method"]][f"{float(r['value']):g}"].append(float(r["return"]))
        timings = os.path.join(args.pipeline_dir, "timings.json")
        if os.path.exists(timings):
            with open(timings) as fh:
                out["pipeline_timings"] = json.load(fh)
    out["mean_return"] = {m: {v: round(sum(x) / len(x), 1) for v, x in vals.items()} for m, vals in table.items()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
