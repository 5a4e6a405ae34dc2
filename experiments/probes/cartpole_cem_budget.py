"""Probe: does a larger CEM budget on the 150-query Cartpole GP help, and can f_hat alone say so?

Usage: python experiments/probes/cartpole_cem_budget.py SEED [planner] [H,N,K,I[,rho] ...]
       (planner: mvr_fvi (default) / mvr_rfvi, or ``true``: CEM MPC on the true simulator with no
       terminal value, the MPC baseline at a larger budget; budgets default to the four below; a fifth entry
       rho makes it the scenario CEM, ``scenario_rho=rho``; env RUN=<preset> reads
       outputs/<preset>/seed_<SEED> instead of planners_cartpole)

For the fitted planner of ``outputs/planners_cartpole/seed_<SEED>`` (the run's own artefact), CEM
with several budgets (H, candidates, elites, iterations) acts on:
- the learned model f_hat (the planner's nominal-mean rollouts from 32 draws of s_0): the return a
  budget would be *chosen* by, with no true-environment query;
- the true nominal simulator (20 episodes, seed 123): reported only, never used to choose.
Prints one JSON line per budget. Numbers quoted in the research log (notes/2026-12-23-report-log.md; robust planning, Cartpole).
"""
import json
import os
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchrl_dr.eval.harness import rollout_returns
from torchrl_dr.pipeline.stages import build_simulator, load_gp_model
from torchrl_dr.planners import as_tensordict_policy, load_planner
from torchrl_dr.planners.policies import ModelCEMPolicy

torch.set_num_threads(1)
seed = int(sys.argv[1])
which = sys.argv[2] if len(sys.argv) > 2 else "mvr_fvi"
run = Path(f"outputs/{os.environ.get('RUN', 'planners_cartpole')}/seed_{seed}")
cfg = OmegaConf.to_container(OmegaConf.load(run / "config.yaml"), resolve=True)
sim = build_simulator(cfg["env"])
settings = cfg["algo"]["mvr_fvi" if which == "true" else which]
stages = json.loads((run / "timings.json").read_text())["stages"]
pdir = None if which == "true" else run / "artefacts" / next(e["artefact"] for e in stages if e["stage"] == f"planner_{which}")
mvr = run / "artefacts" / next(e["artefact"] for e in stages if e["stage"] == "mvr")


class TrueModel:
    """The true simulator in the interface ModelCEMPolicy reads (the MPC baseline: no terminal value)."""

    gamma = float(settings["gamma"])
    actions = torch.tensor([[-1.0], [1.0]], dtype=torch.float64)
    device = torch.device("cpu")

    def step_mean(self, s, a):
        n = sim.query(s.reshape(-1, 4), a.reshape(-1, 1)).reshape(s.shape).to(torch.float64)
        lo, hi = sim.reward_bounds
        return n, (sim.reward(s, a, n) - lo) / (hi - lo)

    def rollout(self, policy, initial, horizon):
        s, ret = initial.to(torch.float64), torch.zeros(initial.shape[0], dtype=torch.float64)
        for _ in range(horizon):
            nxt, r01 = self.step_mean(s, policy(s).to(torch.float64))
            lo, hi = sim.reward_bounds
            ret, s = ret + r01 * (hi - lo) + lo, nxt
        return None, ret

    def value(self, s):
        return torch.zeros(s.shape[:-1], dtype=torch.float64)


if which == "true":
    planner = TrueModel()
else:
    planner, _ = load_planner(load_gp_model(mvr, cfg["env"]), sim, settings, int(cfg["seed"]), pdir)
BUDGETS = [tuple(float(x) if j == 4 else int(x) for j, x in enumerate(b.split(","))) for b in sys.argv[3:]] or [
    (15, 30, 6, 5), (15, 100, 10, 5), (25, 100, 10, 5), (20, 200, 20, 6)]
init = sim.sample_initial_state(32, generator=torch.Generator().manual_seed(7))
for h, n, k, i, *scen in BUDGETS:
    policy = ModelCEMPolicy(planner, horizon=h, num_candidates=n, top_k=k, iterations=i, seed=1,
                            scenario_rho=scen[0] if scen else None)
    t = time.process_time()
    _, model_ret = planner.rollout(policy, init, int(sim.horizon))
    t_model = time.process_time() - t
    t = time.process_time()
    true_ret = rollout_returns(sim, as_tensordict_policy(policy), 20, torch.Generator().manual_seed(123))
    print(json.dumps({"seed": seed, "run": run.parent.name, "planner": which, "budget": [h, n, k, i],
                      "scenario_rho": scen[0] if scen else None, "queries_per_step": h * n * i,
                      "model_return": round(float(model_ret.mean()), 2),
                      "true_nominal": round(float(true_ret.mean()), 2),
                      "true_nominal_se": round(float(true_ret.std() / 20**0.5), 2),
                      "cpu_s_model": round(t_model, 1), "cpu_s_true": round(time.process_time() - t, 1)}), flush=True)
