"""Probe: how the nominal actor-critic and MVR+RFVI [actor-critic-40k-gain-0.5] act on Cartpole.

Usage: python experiments/probes/cartpole_gain_mechanism.py   (needs the finished runs of
``python experiments/launch.py planners_cartpole_ac40k`` and ``rfvi_gain05_cartpole_ac40k``, seeds 0-2)

Reloads both actor-critic planners of every seed and rolls them out from 20 own starts (generator
seed 123) on the true Cartpole at force +0 %, +100 % and +200 %. Prints the mean return, the mean
|action| (the fraction of the force magnitude used), the fraction of steps at the saturated
action (|a| > 0.95), and the fraction of steps with the tip near upright (reward above -0.5).
Numbers quoted in the research log (notes/2026-12-23-report-log.md). The starts differ from the harness's, so the returns differ
from results.csv's.
"""
import json

import torch
from omegaconf import OmegaConf

from torchrl_dr.pipeline import stages
from torchrl_dr.planners import load_planner

RUNS = {"nominal": ("planners_cartpole_ac40k", "mvr_fvi"), "gain-0.5": ("rfvi_gain05_cartpole_ac40k", "mvr_rfvi")}
res = {}
for seed in range(3):
    for label, (name, key) in RUNS.items():
        run = f"outputs/{name}/seed_{seed}"
        cfg = OmegaConf.load(f"{run}/config.yaml")
        env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
        arts = {s["stage"]: s["artefact"] for s in json.load(open(f"{run}/timings.json"))["stages"]}
        art_dir = cfg.artefact_dir
        gp = stages.load_gp_model(f"{art_dir}/{arts['mvr']}", env_cfg)
        sim0 = stages.build_simulator(env_cfg)
        settings = OmegaConf.to_container(cfg.algo[key], resolve=True)
        _, pol = load_planner(gp, sim0, settings, stages.stage_seed(int(cfg.seed), "planner", key),
                              f"{art_dir}/{arts[f'planner_{key}']}")
        for p in (0.0, 1.0, 2.0):
            sim = sim0.perturbed("force_mag", p) if p else sim0
            g = torch.Generator().manual_seed(123)
            s = sim.sample_initial_state(20, generator=g).double()
            ret = torch.zeros(20, dtype=torch.float64)
            absu = sat = up = 0.0
            for _ in range(int(sim.horizon)):
                a = pol(s).double()
                s2 = sim.query(s, a, generator=g).double()
                r = sim.reward(s, a, s2).double()
                ret += r
                absu += float(a.abs().mean())
                sat += float((a.abs() > 0.95).double().mean())
                up += float((r > -0.5).double().mean())
                s = s2
            h = sim.horizon
            res.setdefault((label, p), []).append((float(ret.mean()), absu / h, sat / h, up / h))
for (label, p), v in sorted(res.items(), key=lambda kv: (kv[0][1], kv[0][0])):
    n = len(v)
    m = [sum(x[i] for x in v) / n for i in range(4)]
    print(f"{label:9s} force+{int(p * 100):3d}%  return {m[0]:6.2f}  mean|a| {m[1]:.3f}  saturated {m[2]:.3f}  "
          f"tip near upright {m[3]:.3f}  (seeds {n})")
