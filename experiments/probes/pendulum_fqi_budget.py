"""Probe: at the appendix's MVR+FQI budget, is Pendulum's gap to FQI the model or the budget?

Usage: python experiments/probes/pendulum_fqi_budget.py [OUT.jsonl]
(needs the artefacts of ``python experiments/launch.py chain_value_clip_pendulum`` in
``outputs/chain/artefacts``, seeds 0-2; finished lines of OUT are skipped, so a rerun resumes)

For each seed it takes that run's behaviour policy (SAC trained on f_hat) and trains the default
MVR+FQI learner (angle features, no value clip) on two datasets of 10^6 epsilon-greedy transitions
(epsilon = 0.5, 1000 parallel episodes) that differ only in their dynamics:

- ``model``: the run's own dataset, stepped on f_hat's mean (the paper's chain);
- ``true``: the same behaviour policy and epsilon, stepped on the true pendulum P^o.

The cells (:data:`CELLS`): the appendix's budget, 2000 updates x 100 with main's Polyak
tau = 0.005, on seeds 0-2 with two learner seeds (``seed`` and ``seed + 100``); and the study's
matched control, 5000 x 100 with a hard copy every 200 updates, on seed 1 (where MVR+FQI failed at
-720.6 against FQI's -179.3 on the true behaviour's data). Every policy is scored on the nominal
true pendulum over 32 episodes (starts from generator seed 123). If the
``true`` rows fail as the ``model`` rows do, the model's errors are not what holds MVR+FQI below
FQI at this budget. Numbers quoted in the lab notes of the offline-chain study.
"""
import json
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchrl_dr.data import generate_dataset
from torchrl_dr.data.dataset import load_dataset
from torchrl_dr.envs import SimulatorEnv
from torchrl_dr.eval.harness import rollout_returns
from torchrl_dr.modules import EpsilonGreedy
from torchrl_dr.pipeline import stages
from torchrl_dr.pipeline.stages.behaviour import load_sac_actor
from torchrl_dr.pipeline.stages.offline import build_loss
from torchrl_dr.trainers import OfflineTrainer

STORE = Path("outputs/chain/artefacts")
RUN = "chain_value_clip_pendulum"
EPISODES = 32
#: (updates, target_update, seeds, learner-seed offsets)
CELLS = [(2000, "soft", (0, 1, 2), (0, 100)), (5000, "hard", (1,), (0,))]


def nominal_return(policy, sim) -> float:
    """Mean return of ``policy`` over EPISODES nominal episodes of ``sim`` (the evaluation harness)."""
    return float(rollout_returns(sim, policy, EPISODES, torch.Generator().manual_seed(123)).mean())


def true_dataset(seed: int, cfg, names: dict, work: Path):
    path = work / f"true_data_seed{seed}"
    if not (path / "done").exists():
        env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
        sim = stages.build_simulator(env_cfg)
        torch.manual_seed(seed)
        actor = load_sac_actor(STORE / names["behavior_model"], sim)
        low, high = sim.action_bounds
        policy = EpsilonGreedy(actor, low, high, float(cfg.algo.mvr_fqi.epsilon), torch.Generator().manual_seed(seed))
        env = SimulatorEnv(stages.build_simulator(env_cfg), seed=seed + 777)
        generate_dataset(env, policy, int(cfg.behavior.dataset.num_transitions), path,
                         num_envs=int(cfg.behavior.dataset.num_envs), k_samples=0)
        (path / "done").write_text("")
    return load_dataset(path)


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "outputs/probes/pendulum_fqi_budget.jsonl")
    out.parent.mkdir(parents=True, exist_ok=True)
    done = {(r["updates"], r["target_update"], r["seed"], r["data"], r["learner_seed"]) for r in map(json.loads, out.read_text().splitlines())} \
        if out.exists() else set()
    torch.set_num_threads(1)
    for updates, target, seeds, offsets in CELLS:
        for offset, seed in ((o, s) for o in offsets for s in seeds):
            cfg = OmegaConf.load(f"outputs/{RUN}/seed_{seed}/config.yaml")
            cfg.algo.target_update = target
            cfg.algo.mvr_fqi.steps = updates
            env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
            timings = json.loads(Path(f"outputs/{RUN}/seed_{seed}/timings.json").read_text())
            names = {s["stage"]: s["artefact"] for s in timings["stages"]}
            sim = stages.build_simulator(env_cfg)
            for data in ("true", "model"):
                lseed = seed + offset
                if (updates, target, seed, data, lseed) in done:
                    continue
                rb = load_dataset(STORE / names["dataset_model"]) if data == "model" else \
                    true_dataset(seed, cfg, names, out.parent)
                method = OmegaConf.to_container(cfg.algo.mvr_fqi, resolve=True)
                method.update(value_clip=False, tag="")
                algo = OmegaConf.to_container(cfg.algo, resolve=True)
                torch.manual_seed(lseed)
                loss = build_loss(method, algo, env_cfg, lseed)
                trainer = OfflineTrainer(
                    loss, rb, total_updates=int(method["steps"]), batch_size=int(method["batch_size"]),
                    lr=float(algo["lr"]), tau=float(algo["tau"]), target_update=algo["target_update"],
                    target_update_period=int(algo["target_update_period"]), adam_impl="fused",
                    log_every=10**9, checkpoint_every=0, progress_bar=False, seed=lseed)
                t0 = time.perf_counter()
                trainer.train()
                policy = loss.policy(num_samples=int(cfg.eval.policy_samples), seed=lseed)
                row = {"seed": seed, "data": data, "learner_seed": lseed, "updates": int(method["steps"]),
                       "batch_size": int(method["batch_size"]), "target_update": algo["target_update"],
                       "target_update_period": int(algo["target_update_period"]),
                       "train_s": round(time.perf_counter() - t0, 1), "nominal_return": round(nominal_return(policy, sim), 1)}
                print(json.dumps(row), flush=True)
                with out.open("a") as f:
                    f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
