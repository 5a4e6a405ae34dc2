"""The planners' actor-critic route at Reacher sizes: SACLoss per run, lean per run, S runs stacked.

Side by side in one invocation, on one 2000-point GP of the MuJoCo Reacher (random transitions,
the pipeline's hyperparameters; ``--points``) and the Reacher preset's planner settings (K = 4
atoms, KL at rho 0.1, 256 x 256 networks, batch 256, 16 model episodes, 4 updates per model
step), ``--runs`` seeds of ``--updates`` updates each are fitted three ways:

* ``sacloss``: :meth:`RobustActorCritic.fit` per run (TorchRL's ``SACLoss``; the default route);
* ``lean``: :func:`fit_actor_critics_stacked` per run (one run: the plain-tensor maths);
* ``stacked``: :func:`fit_actor_critics_stacked` on all runs at once.

Every fit includes its model rollouts, its warm-up (``--warmup`` random transitions) and one
evaluation on f_hat at the end. The three ways alternate ``--repeats`` times, so they see the same
machine load. ``updates_per_s`` is per run (updates of one run / the seconds that run costs).

Usage: ``python benchmarks/bench_actor_critic_stacked.py [--runs 3] [--updates 400] [--repeats 1] [--threads 1]``.
Prints one JSON object ``{"sacloss": ..., "lean": ..., "stacked": ..., "ratio": ..., "setup": ...}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch


def _setup(points: int):
    from torchrl_dr.envs import make_simulator
    from torchrl_dr.models import GPDynamicsModel

    sim = make_simulator("reacher")
    gp = GPDynamicsModel.from_simulator(sim)
    g = torch.Generator().manual_seed(0)
    s = sim.sample_state_space(points, generator=g)
    lo, hi = sim.action_bounds
    a = lo + (hi - lo) * torch.rand(points, lo.numel(), generator=g, dtype=lo.dtype)
    gp.add_transitions(s, a, sim.query(s, a))
    return sim, gp


def _settings(updates: int, warmup: int) -> dict:
    from omegaconf import OmegaConf

    from torchrl_dr.config import PlannerConfig

    s = OmegaConf.to_container(OmegaConf.structured(PlannerConfig(
        robust=True, target="ksample", divergence="kl", rho=0.1, gamma=0.95, num_samples=4, route="actor_critic",
        value="mlp", num_actions=7,
        price_episodes=16)))
    s["actor_critic"].update(updates=updates, init_random_transitions=warmup, log_every=updates, checkpoint_every=0)
    return s


def _acs(gp, sim, settings, runs: int):
    from torchrl_dr.planners.build import _actor_critic, make_planner

    return [_actor_critic(make_planner(gp, sim, settings, s), settings, s, "main") for s in range(runs)]


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--updates", type=int, default=400)
    ap.add_argument("--warmup", type=int, default=512)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    for name in ("runs", "updates", "points", "repeats", "threads"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)
    from torchrl_dr.loggers import library_logs_to_stderr
    from torchrl_dr.planners.actor_critic_stacked import fit_actor_critics_stacked

    library_logs_to_stderr()  # stdout is exactly one JSON object

    sim, gp = _setup(args.points)
    settings = _settings(args.updates, args.warmup)
    walls = {"sacloss": [], "lean": [], "stacked": []}
    for _ in range(args.repeats):
        acs = _acs(gp, sim, settings, args.runs)
        walls["sacloss"].append(_time(lambda: [ac.fit() for ac in acs]))
        acs = _acs(gp, sim, settings, args.runs)
        walls["lean"].append(_time(lambda: [fit_actor_critics_stacked([ac]) for ac in acs]))
        acs = _acs(gp, sim, settings, args.runs)
        walls["stacked"].append(_time(lambda: fit_actor_critics_stacked(acs)))
    out = {}
    for k, w in walls.items():
        wall = statistics.median(w)
        out[k] = {"wall_s_all_runs": w, "updates_per_s": args.runs * args.updates / wall}
    out["ratio"] = {"lean_vs_sacloss": out["lean"]["updates_per_s"] / out["sacloss"]["updates_per_s"],
                    "stacked_vs_sacloss": out["stacked"]["updates_per_s"] / out["sacloss"]["updates_per_s"],
                    "stacked_vs_lean": out["stacked"]["updates_per_s"] / out["lean"]["updates_per_s"]}
    out["setup"] = {"runs": args.runs, "updates": args.updates, "warmup_transitions": args.warmup,
                    "gp_points": args.points, "repeats": args.repeats, "threads": args.threads,
                    "state_dim": int(sim.state_bounds[0].numel()), "atoms": 4, "batch_size": 256, "hidden": [256, 256],
                    "torch": torch.__version__, "cpu": platform.processor() or platform.machine(),
                    "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
