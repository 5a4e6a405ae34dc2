"""Uncertainty-calibrated radius vs hand-tuned rho under perturbation (Pendulum, KL set).

One linear main: learn the Pendulum GP by MVR (60 queries, the paper's budget), then plan with
robust fitted value iteration on the GP (torchrl_dr.planners) for

* the nominal model (rho -> 0),
* hand-tuned global radii rho in --hand-rhos,
* the calibrated global radius (max over a uniform pool of rho(s, a) = beta^2 ||sigma_n||^2 / (2 sigma^2)),
* the calibrated per-(s, a) radius rho(s, a) inside the K-sample duals,

and evaluate each policy on the true simulator with the pole length perturbed by p (l = 1 + p).
Prints one JSON object (mean return per method and perturbation, fit seconds, radii).

    python examples/calibrated_radius.py --out calibrated_radius.json
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from tensordict.nn import TensorDictModule

from torchrl_dr import GPDynamicsModel, GridValueFunction, MVRCollector, make_simulator, planner_from_gp, rollout_returns
from torchrl_dr.registry import DIVERGENCES
from torchrl_dr.theory import CalibratedRadius, bayesian_beta


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=60)
    p.add_argument("--strategy", default="mvr", choices=["mvr", "random"])
    p.add_argument("--divergence", default="kl", choices=list(DIVERGENCES))
    p.add_argument("--hand-rhos", type=float, nargs="+", default=[0.1, 0.5, 2.0])
    p.add_argument("--delta", type=float, default=0.05)
    p.add_argument("--gamma", type=float, default=0.98)
    p.add_argument("--iterations", type=int, default=80)
    p.add_argument("--states", type=int, default=1000)
    p.add_argument("--grid", type=int, default=31)
    p.add_argument("--num-actions", type=int, default=11)
    p.add_argument("--num-samples", type=int, default=16)
    p.add_argument("--perturbations", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0])
    p.add_argument("--knob", default="l")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    torch.manual_seed(args.seed)

    sim = make_simulator("pendulum")
    gp = GPDynamicsModel.from_simulator(sim)
    t0 = time.perf_counter()
    MVRCollector(sim, gp, args.budget, strategy=args.strategy, seed=args.seed, progress=False).run()
    mvr_s = time.perf_counter() - t0

    beta = bayesian_beta(args.delta, sim.state_dim)
    calibrated = CalibratedRadius(gp, beta, args.divergence)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    g = torch.Generator().manual_seed(args.seed + 1)
    pool_s = lo + (hi - lo) * torch.rand(4096, sim.state_dim, generator=g, dtype=lo.dtype)
    pool_a = alo + (ahi - alo) * torch.rand(4096, sim.action_dim, generator=g, dtype=lo.dtype)
    per_sa = calibrated(pool_s, pool_a)
    rho_global = calibrated.global_radius(pool_s, pool_a)
    if args.divergence == "tv":
        rho_global = min(rho_global, 1.0)

    methods: dict[str, object] = {"nominal": 1e-4}
    methods.update({f"hand_rho={r:g}": r for r in args.hand_rhos})
    methods[f"calibrated_global={rho_global:.3g}"] = rho_global
    methods["calibrated_per_sa"] = lambda s, a: calibrated(s, a)

    results: dict[str, dict] = {}
    for label, rho in methods.items():
        vf = GridValueFunction(lo, hi, [args.grid, args.grid], periodic_dims=sim.angle_dims)
        planner = planner_from_gp(gp, sim, vf, num_actions=args.num_actions, gamma=args.gamma,
                                  divergence=args.divergence, rho=rho, num_samples=args.num_samples)
        hist = planner.fit(args.iterations, args.states, torch.Generator().manual_seed(args.seed + 2))
        policy = TensorDictModule(planner.policy(seed=args.seed + 3), in_keys=["observation"], out_keys=["action"])
        returns = {}
        for pert in args.perturbations:
            test_sim = sim.perturbed(args.knob, pert)
            ret = rollout_returns(test_sim, policy, args.episodes, torch.Generator().manual_seed(args.seed + 4))
            returns[f"{pert:g}"] = round(float(ret.mean()), 2)
        results[label] = {"mean_return": returns, "avg_over_perturbations": round(sum(returns.values()) / len(returns), 2),
                          "fit_s": round(hist.seconds, 1), "final_max_change": round(hist.max_change[-1], 4)}
        print(label, results[label], flush=True)

    out = {
        "env": "pendulum", "knob": args.knob, "divergence": args.divergence, "strategy": args.strategy,
        "budget": args.budget, "mvr_s": round(mvr_s, 2), "beta": round(beta, 4),
        "rho_per_sa": {"min": round(float(per_sa.min()), 4), "median": round(float(per_sa.median()), 4),
                       "max": round(float(per_sa.max()), 4)},
        "episodes": args.episodes, "gamma": args.gamma, "iterations": args.iterations, "results": results,
    }
    print(json.dumps(out))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
