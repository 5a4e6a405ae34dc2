"""MVR + RFQI on Pendulum, composed by hand (no hydra): the paper's two modules in one file.

Module 1: learn the nominal dynamics with n = 60 Maximum-Variance-Reduction queries of the
simulator (generative model) -> GP world model f_hat_n -> a TorchRL env on f_hat_n.
Module 2: train a non-robust SAC behaviour policy *on the learned model*, roll it epsilon-greedily
on the model into an offline dataset D, fit Robust FQI (TV, rho) and plain FQI on D, and evaluate
both under length perturbations of the true pendulum, 20 episodes a point.

    python examples/mvr_rfqi_pendulum.py                # small budgets, a few minutes on 2 cores
    python examples/mvr_rfqi_pendulum.py --paper        # the appendix's budgets (Table 3, top)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from torchrl_dr import (
    EpsilonGreedy,
    EvalMethod,
    FQILoss,
    GPDynamicsModel,
    GPModelEnv,
    MVRCollector,
    OfflineTrainer,
    Perturbation,
    RFQILoss,
    evaluate,
    generate_dataset,
    load_dataset,
    make_report,
    make_simulator,
    train_sac,
    write_results,
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--paper", action="store_true", help="full budgets of the paper's appendix")
    p.add_argument("--tiny", action="store_true", help="tiny budgets (a check that it runs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="output directory (default: a temporary one)")
    args = p.parse_args()
    sac_steps, data_size, rfqi_steps, fqi_steps, episodes = (
        (20_000, 1_000_000, 5000, 2000, 20) if args.paper
        else (300, 2000, 20, 20, 2) if args.tiny
        else (3000, 50_000, 1000, 1000, 20)
    )
    out = Path(args.out or tempfile.mkdtemp(prefix="mvr_rfqi_"))
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)

    # --- Module 1: MVR on the true simulator (every query counted) ----------------------------
    sim = make_simulator("pendulum")
    model = GPDynamicsModel.from_simulator(sim)  # the paper's fixed GP hyperparameters
    MVRCollector(sim, model, budget=60, num_candidates=1000, seed=args.seed).run()
    print(f"MVR: {sim.num_queries} simulator queries")
    model_env = GPModelEnv(model, sim, mode="mean", seed=args.seed, project_to_state_box=True)  # predictions kept in S

    # --- behaviour policy and offline data, both on the learned model -------------------------
    actor, info = train_sac(model_env, sac_steps, batch_size=64 if args.tiny else 256, progress=print)
    low, high = sim.action_bounds
    behaviour = EpsilonGreedy(actor, low, high, epsilon=0.5, generator=torch.Generator().manual_seed(args.seed))
    generate_dataset(model_env, behaviour, data_size, out / "data", num_envs=min(1000, data_size))
    data = load_dataset(out / "data")  # memory-mapped LazyMemmapStorage files

    # --- Module 2: robust (RFQI, TV ball of radius rho) and nominal (FQI) policies -------------
    # every network sees theta as (cos, sin); the data are deterministic (s' = mu_n), so the TV target
    # is its closed form (1 - rho) y + rho min(y, m), with m from a fixed uniform sample of S
    boxes = dict(action_bounds=sim.action_bounds, observation_bounds=sim.state_bounds, reward_bounds=sim.reward_bounds,
                 angle_dims=sim.angle_dims)
    rfqi = RFQILoss(sim.state_dim, sim.action_dim, divergence="tv", rho=0.3, sample_mode="single",
                    tv_target="closed_form", tv_floor="state_sample", **boxes)
    fqi = FQILoss(sim.state_dim, sim.action_dim, **boxes)
    for loss, steps in ((rfqi, rfqi_steps), (fqi, fqi_steps)):
        loss.make_value_estimator(gamma=0.99)
        OfflineTrainer(loss, data, total_updates=steps, batch_size=100, lr=1e-3, tau=0.005, seed=args.seed).train()

    # --- evaluation on the perturbed true simulator, then Figure 1 (a) and Table 2 -------------
    methods = [EvalMethod("MVR+RFQI", rfqi.policy(), queries=sim.num_queries),
               EvalMethod("MVR+FQI", fqi.policy(), queries=sim.num_queries)]
    lengths = Perturbation("length", knob="l", values=[-0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    rows = evaluate(sim, methods, [lengths], episodes=episodes, seed=args.seed, progress=print)
    write_results(rows, out / "results.csv")
    make_report(out)
    print(f"outputs in {out}")


if __name__ == "__main__":
    main()
