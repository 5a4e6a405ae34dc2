"""Refit a system's GP hyperparameters by ML-II (gpytorch) and compare them with the shipped ones.

Draws ``--fit-points`` uniform random transitions of the system (noise-free simulator) in the
normalised box, fits ℓ and α per output by maximising the exact marginal likelihood with the noise
std fixed at 0.01 (as in the paper's code base), starting from the shipped values and from unit
values, and evaluates every candidate set on ``--test-points`` held-out uniform transitions: the GP
(trained on the fit points) mean's RMSE per output and overall (normalised delta units), and the
mean negative log predictive density (NLPD, noise included).

Prints one JSON object with the metrics of ``shipped``, ``fit_from_shipped``, ``fit_from_ones`` and
the fitted values (copy the better set into ``torchrl_dr/gp_hyperparams.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import torch

from torchrl_dr.envs import make_simulator
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.registry import system, system_names
from torchrl_dr.models.gp_fit import fit_exact_gp_hyperparameters
from torchrl_dr.loggers import library_logs_to_stderr


def uniform_transitions(sim, num: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    s = lo + (hi - lo) * torch.rand(num, sim.state_dim, generator=g)
    a = alo + (ahi - alo) * torch.rand(num, sim.action_dim, generator=g)
    return s, a, sim.query(s, a)


def evaluate(sim, hp: dict, train, test) -> dict:
    model = GPDynamicsModel.from_simulator(sim, hyperparams=hp)
    model.add_transitions(*train)
    s, a, f = test
    x = model.normalize_input(s, a)
    y = model.normalize_delta(s, f)
    mean, var = model.posterior(x)
    err = mean - y
    tot_var = var + model.noise_var
    nlpd = 0.5 * (torch.log(2 * math.pi * tot_var) + err**2 / tot_var)
    return {
        "rmse": float(err.pow(2).mean().sqrt()),
        "rmse_per_output": [round(float(v), 6) for v in err.pow(2).mean(0).sqrt()],
        "nlpd": float(nlpd.mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", default="reacher", choices=system_names())
    parser.add_argument("--fit-points", type=int, default=1500)
    parser.add_argument("--test-points", type=int, default=2000)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--init", nargs="+", default=["shipped", "ones"],
                        help="starting points: shipped, ones, or a name in torchrl_dr.gp_hyperparams "
                             "(e.g. REACHER_FIT)")
    parser.add_argument("--outputs", nargs="+", type=int, default=None,
                        help="fit only these outputs (the others keep the starting values)")
    args = parser.parse_args()
    sim = make_simulator(args.system)
    shipped = system(args.system).gp_hyperparams
    train = uniform_transitions(sim, args.fit_points, args.seed)
    test = uniform_transitions(sim, args.test_points, args.seed + 1)
    ref = GPDynamicsModel.from_simulator(sim, hyperparams=shipped)
    x = ref.normalize_input(train[0], train[1])
    y = ref.normalize_delta(train[0], train[2])
    out: dict = {"system": args.system, "fit_points": args.fit_points, "test_points": args.test_points,
                 "iterations": args.iterations, "outputs": args.outputs,
                 "shipped": evaluate(sim, shipped, train, test)}
    from torchrl_dr import gp_hyperparams as hp_module

    do = ref.output_dim
    outs = list(range(do)) if args.outputs is None else args.outputs
    for init_name in args.init:
        if init_name == "ones":
            ls0, a0 = torch.ones(do, ref.input_dim, dtype=torch.float64), torch.ones(do, dtype=torch.float64)
        elif init_name == "shipped":
            ls0, a0 = ref.lengthscales.clone(), ref.signal_std.clone()
        else:
            start = GPDynamicsModel.from_simulator(sim, hyperparams=getattr(hp_module, init_name))
            ls0, a0 = start.lengthscales.clone(), start.signal_std.clone()
        if init_name != "shipped" and init_name != "ones":
            out[f"start_{init_name}"] = evaluate(
                sim, {"lengthscales": ls0.tolist(), "signal_std": a0.tolist(), "noise_std": 0.01}, train, test)
        name = f"fit_from_{init_name}"
        t0 = time.perf_counter()
        part = fit_exact_gp_hyperparameters(
            x, y[:, outs], lengthscales=ls0[outs], signal_std=a0[outs],
            noise_std=0.01, fix_noise=True, iterations=args.iterations, lr=args.lr,
        )
        fit = {"lengthscales": ls0.clone(), "signal_std": a0.clone(), "mll": part["mll"]}
        fit["lengthscales"][outs] = part["lengthscales"]
        fit["signal_std"][outs] = part["signal_std"]
        hp = {"lengthscales": [[float(f"{v:.4g}") for v in row] for row in fit["lengthscales"].tolist()],
              "signal_std": [float(f"{v:.4g}") for v in fit["signal_std"].tolist()], "noise_std": 0.01}
        out[name] = {**evaluate(sim, hp, train, test), "mll": float(fit["mll"]),
                     "seconds": round(time.perf_counter() - t0, 1), "hyperparameters": hp}
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
