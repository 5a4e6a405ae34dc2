"""Probe: CEM MPC on the TRUE Reacher simulator (an upper reference for the CEM route), seed 0.

Usage: python experiments/probes/reacher_cem.py true H N K I
       python experiments/probes/reacher_cem.py gp H N K I [use_v]   (CEM on the planner's GP model,
       with the fitted MVR+FVI value as terminal value when use_v=1; needs outputs/planners_reacher/seed_0)

Prints the nominal mean return over 20 episodes (one batch, seed 123) and the CPU seconds.
Numbers quoted in the research log (notes/2026-12-23-report-log.md; robust planning, Reacher).
"""
import sys, time, torch
from pathlib import Path
from omegaconf import OmegaConf
from torchrl_dr.pipeline.stages import build_simulator, load_gp_model
from torchrl_dr.planners import as_tensordict_policy, load_planner
from torchrl_dr.planners.policies import ModelCEMPolicy
from torchrl_dr.eval.harness import rollout_returns

torch.set_num_threads(1)
RUN = Path("outputs/planners_reacher/seed_0")
cfg = OmegaConf.to_container(OmegaConf.load(RUN / "config.yaml"), resolve=True)
sim = build_simulator(cfg["env"])
mode, (H, N, K, I) = sys.argv[1], (int(x) for x in sys.argv[2:6])


class TrueModel:
    """The true simulator in the planner interface ModelCEMPolicy reads (step_mean, value, gamma)."""

    gamma = 0.95
    actions = torch.tensor([[-1.0, -1.0], [1.0, 1.0]], dtype=torch.float64)

    def step_mean(self, s, a):
        n = sim.query(s.reshape(-1, 8), a.reshape(-1, 2)).reshape(s.shape)
        lo, hi = sim.reward_bounds
        return n, (sim.reward(s, a, n) - lo) / (hi - lo)

    def value(self, s):
        return torch.zeros(s.shape[:-1], dtype=torch.float64)


if mode == "true":
    planner = TrueModel()
else:
    settings = cfg["algo"]["mvr_fvi"]
    mvr = next((RUN / "artefacts").glob("mvr-*"))
    import json  # the run's own planner artefact (the store also holds other presets' planners)
    stages = json.loads((RUN / "timings.json").read_text())["stages"]
    pdir = RUN / "artefacts" / next(e["artefact"] for e in stages if e["stage"] == "planner_mvr_fvi")
    planner, _ = load_planner(load_gp_model(mvr, cfg["env"]), sim, settings, int(cfg["seed"]), pdir)
    if len(sys.argv) > 6 and not int(sys.argv[6]):
        planner.value = lambda s: torch.zeros(s.shape[:-1], dtype=torch.float64)
policy = ModelCEMPolicy(planner, horizon=H, num_candidates=N, top_k=K, iterations=I, seed=1)
t = time.process_time()
ret = rollout_returns(sim, as_tensordict_policy(policy), 20, torch.Generator().manual_seed(123))
print(mode, sys.argv[2:], "nominal mean", round(ret.mean().item(), 2), "se", round(ret.std().item() / 20**0.5, 2),
      "cpu s", round(time.process_time() - t, 1))
