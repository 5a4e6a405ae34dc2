"""Probe: how MVR+FVI and MVR+RFVI [delta-0.5] act on the nominal and the +100 % pendulum.

Usage: python experiments/probes/pendulum_delta_mechanism.py   (needs the finished runs of
``python experiments/launch.py delta05_heldout_pendulum``, seeds 3-9)

Reloads both planners of every held-out seed and rolls them out from 20 own starts (generator
seed 123) on the true pendulum at length +0 % and +100 %. Prints the mean return, the mean |torque|
and the fraction of steps with cos(theta) > 0.95 (upright). Numbers quoted in the research log (notes/2026-12-23-report-log.md).
The starts differ from the harness's, so the returns differ from results.csv's.
"""
import glob

import torch
from omegaconf import OmegaConf
from torchrl_dr.pipeline import stages
from torchrl_dr.planners import load_planner
res = {}
for seed in range(3, 10):
    run = f"outputs/delta05_heldout_pendulum/seed_{seed}"
    cfg = OmegaConf.load(f"{run}/config.yaml")
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    mvr = glob.glob(f"{run}/artefacts/mvr-*")[0]
    gp = stages.load_gp_model(mvr, env_cfg)
    sim0 = stages.build_simulator(env_cfg)
    for name, label in (("mvr_fvi", "FVI"), ("mvr_rfvi", "delta")):
        art = glob.glob(f"{run}/artefacts/planner_{name}-*")[0]
        settings = OmegaConf.to_container(cfg.algo[name], resolve=True)
        pseed = stages.stage_seed(int(cfg.seed), "planner", name)
        _, pol = load_planner(gp, sim0, settings, pseed, art)
        for p in (0.0, 1.0):
            sim = sim0.perturbed("l", p) if p else sim0
            g = torch.Generator().manual_seed(123)
            s = sim.sample_initial_state(20, generator=g).double()
            ret = torch.zeros(20, dtype=torch.float64); absu = 0.0; up = 0.0; energy_gap = []
            for t in range(int(sim.horizon)):
                a = pol(s).double()
                s2 = sim.query(s, a, generator=g).double()
                ret += sim.reward(s, a, s2).double()
                absu += float(a.abs().mean()); up += float((torch.cos(s[:, 0]) > 0.95).double().mean())
                s = s2
            res.setdefault((label, p), []).append((float(ret.mean()), absu / sim.horizon, up / sim.horizon))
for (label, p), v in sorted(res.items()):
    n = len(v)
    print(f"{label:6s} length+{int(p*100):3d}%  return {sum(x[0] for x in v)/n:8.1f}  mean|u| {sum(x[1] for x in v)/n:.3f}  time upright {sum(x[2] for x in v)/n:.3f}  (seeds {n})")
