"""Diagnostics of one pipeline run: is the behaviour chain (SAC on f_hat_n -> data -> FQI) sound?

Usage: python experiments/diagnose.py outputs/<name>/seed_<s> [--episodes 20]

Prints one JSON object:
  sac_model_on_true:  return of the SAC actor trained on the learned model, run on the true P^o (nominal)
  sac_model_on_model: the same actor's return inside the learned model (mean dynamics)
  sac_true_on_true:   the SAC baseline (trained on P^o) on P^o
  eps_greedy_*:       the epsilon-greedy behaviour policies on P^o (what the datasets look like)
  datasets:           mean one-step reward of every dataset, x horizon (comparable to returns)
  offline:            last logged losses / Q of every offline method
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_dr.modules import EpsilonGreedy
from torchrl_dr.eval.harness import rollout_returns
from torchrl_dr.eval.stats import mean_se
from torchrl_dr.pipeline import stages
from omegaconf import OmegaConf


def model_return(run_dir, env_cfg, cfg, actor, episodes, seed):
    mvr = [a for a in arts(run_dir) if a.startswith("mvr-")][0]
    model = stages.load_gp_model(run_dir / "artefacts" / mvr, env_cfg)
    sim = stages.build_simulator(env_cfg)
    env = stages.make_model_env(model, sim, "mean", seed, 0, False, bool(cfg.model.get("project_to_state_box", True)))
    td = env.reset(TensorDict({}, batch_size=[episodes]))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        ro = env.rollout(sim.horizon, actor, tensordict=td, auto_reset=False, break_when_any_done=False)
    return float(ro.get(("next", "reward")).sum(-2).mean())


def arts(run_dir):
    t = json.loads((run_dir / "timings.json").read_text())
    return [e["artefact"] for e in t["stages"]]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, default=20)
    a = p.parse_args()
    run_dir = Path(a.run_dir)
    cfg = OmegaConf.load(run_dir / "config.yaml")
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    sim = stages.build_simulator(env_cfg)
    out = {"run_dir": str(run_dir)}
    names = arts(run_dir)
    root = run_dir / "artefacts"

    def true_ret(policy, seed=123):
        g = torch.Generator().manual_seed(seed)
        r = rollout_returns(sim, policy, a.episodes, g)
        mean, se = mean_se(r.flatten().tolist())
        return [round(mean, 1), round(se, 1)]

    low, high = sim.action_bounds
    for stage, label in (("behavior_model", "sac_model"), ("baseline_true", "sac_true")):
        found = [n for n in names if n.startswith(stage + "-")]
        if not found:
            continue
        actor = stages.load_sac_actor(root / found[0], sim)
        out[f"{label}_on_true"] = true_ret(actor)
        if stage == "behavior_model":
            out["sac_model_on_model"] = round(model_return(run_dir, env_cfg, cfg, actor, a.episodes, 7), 1)
        meta = json.loads((root / found[0] / "meta.json").read_text())
        out[f"{label}_train_final_return"] = meta.get("final_return", meta.get("meta", {}).get("final_return"))
        for eps in sorted({float(getattr(cfg.algo, m).epsilon) for m in ("mvr_rfqi", "rfqi")}):
            pol = EpsilonGreedy(actor, low, high, eps, torch.Generator().manual_seed(5))
            out[f"eps_greedy_{label}_{eps}_on_true"] = true_ret(pol)
    out["datasets"] = {}
    for n in names:
        if n.startswith("dataset_"):
            meta = json.loads((root / n / "meta.json").read_text())
            m = meta.get("mean_reward", meta.get("meta", {}).get("mean_reward"))
            out["datasets"][n] = {"mean_reward": m, "x_horizon": None if m is None else round(m * sim.horizon, 1),
                                  "projected_fraction": meta.get("projected_fraction", meta.get("meta", {}).get("projected_fraction"))}
    out["offline"] = {}
    for n in names:
        if n.startswith("offline_"):
            # the trainer's CSV logger: logs/train/scalars/<name>.csv with rows "step,value"
            scalars = root / n / "logs" / "train" / "scalars"
            last = {}
            for f in sorted(scalars.glob("*.csv")) if scalars.is_dir() else []:
                rows = [line.split(",") for line in f.read_text().splitlines() if line]
                if rows:
                    last[f.stem] = {"step": int(rows[-1][0]), "value": round(float(rows[-1][1]), 4)}
            out["offline"][n] = last
    print(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
