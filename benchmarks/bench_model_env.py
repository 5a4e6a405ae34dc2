"""Transitions/s of GPModelEnv (n = 2000 training points, batch 1024) vs the true Reacher simulator.

The GP is trained on ``--train`` uniform random Reacher transitions (shipped Reacher hyperparameters)
and stepped through TorchRL (``env.step`` on a [1024] TensorDict) in ``mean`` mode, ``sample`` mode
and with K = 8 next-state samples; the simulator is stepped the same way through ``SimulatorEnv``,
and also called raw (``Simulator.query`` + ``reward``).

Prints one JSON object::

    {"model_env_tps", "model_env_sample_tps", "model_env_k8_tps", "simulator_tps",
     "simulator_query_tps", "train_points", "batch", ...}
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch
from tensordict import TensorDict

from torchrl_dr.envs import GPModelEnv, SimulatorEnv, make_simulator
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.loggers import library_logs_to_stderr


def _tps(step, batch: int, min_time: float, repeats: int) -> float:
    step()  # warm-up
    best = 0.0
    for _ in range(repeats):
        calls, t0 = 0, time.perf_counter()
        while True:
            step()
            calls += 1
            el = time.perf_counter() - t0
            if el >= min_time:
                break
        best = max(best, calls * batch / el)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--min-time", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    sim = make_simulator("reacher")
    g = torch.Generator().manual_seed(0)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    s = lo + (hi - lo) * torch.rand(args.train, sim.state_dim, generator=g)
    a = alo + (ahi - alo) * torch.rand(args.train, sim.action_dim, generator=g)
    model = GPDynamicsModel.from_simulator(sim, hyperparams="reacher")
    model.add_transitions(s, a, sim.query(s, a))
    init = sim.sample_initial_state(args.batch, generator=g)
    act = alo + (ahi - alo) * torch.rand(args.batch, sim.action_dim, generator=g)
    td = TensorDict({"observation": init, "action": act, "step_count": torch.zeros(args.batch, 1, dtype=torch.int64)},
                    [args.batch])
    res: dict[str, object] = {"train_points": args.train, "batch": args.batch}
    for key, kw in (("model_env_tps", dict(mode="mean")), ("model_env_sample_tps", dict(mode="sample")),
                    ("model_env_k8_tps", dict(mode="mean", num_samples=8))):
        env = GPModelEnv(model, sim, seed=0, **kw)
        res[key] = round(_tps(lambda env=env: env.step(td.clone()), args.batch, args.min_time, args.repeats), 1)
    senv = SimulatorEnv(sim, seed=0)
    res["simulator_tps"] = round(_tps(lambda: senv.step(td.clone()), args.batch, args.min_time, args.repeats), 1)

    def raw():
        nxt = sim.query(init, act)
        sim.reward(init, act, nxt)

    res["simulator_query_tps"] = round(_tps(raw, args.batch, args.min_time, args.repeats), 1)
    res["load_avg_1min_before_after"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    res["torch_threads"] = torch.get_num_threads()
    print(json.dumps(res))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
