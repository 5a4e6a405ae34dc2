"""Gradient-update throughput of the pipeline's learners, fused vs. foreach Adam (one JSON object).

Measures, in one run: SAC (TorchRL ``SACLoss``, rl-zoo Pendulum sizes 256-256, batch 256) and
the offline FQI / RFQI-TV (single-sample) losses at batch 100 and 500 on Pendulum shapes, each
with ``torch.optim.Adam(fused=True)`` and ``foreach=True``. Usage:
``python benchmarks/bench_updates.py [--threads N] [--updates U]``.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from tensordict import TensorDict
from torchrl_dr.loggers import library_logs_to_stderr


def _sac(batch_size: int, fused: bool, updates: int) -> float:
    from torchrl.objectives import SACLoss, SoftUpdate

    from torchrl_dr.modules.sac import make_sac_actor, make_sac_qvalue

    torch.manual_seed(0)
    actor = make_sac_actor(2, torch.tensor([-2.0]), torch.tensor([2.0]), (256, 256))
    q = make_sac_qvalue(2, 1, (256, 256))
    with torch.no_grad():
        probe = TensorDict({"observation": torch.zeros(1, 2)}, [1])
        actor(probe)
        q(probe)
    loss = SACLoss(actor, q, num_qvalue_nets=2, loss_function="l2", target_entropy=-1.0)
    loss.make_value_estimator(gamma=0.99)
    upd = SoftUpdate(loss, tau=0.005)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3, fused=fused, foreach=None if fused else True)
    n = 10000
    data = TensorDict({
        "observation": torch.randn(n, 2), "action": torch.rand(n, 1) * 4 - 2,
        ("next", "observation"): torch.randn(n, 2), ("next", "reward"): -torch.rand(n, 1),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])

    def step(i):
        idx = torch.randint(0, n, (batch_size,))
        out = loss(data[idx])
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        upd.step()

    for i in range(10):
        step(i)
    t0 = time.perf_counter()
    for i in range(updates):
        step(i)
    return updates / (time.perf_counter() - t0)


def _offline(robust: bool, batch_size: int, fused: bool, updates: int) -> float:
    from torchrl.objectives import SoftUpdate

    from torchrl_dr.envs import make_simulator
    from torchrl_dr.pipeline.stages.offline import build_loss

    sim = make_simulator("pendulum")
    method = {"robust": robust, "rho": 0.5, "divergence": "tv", "k_samples": 0}
    loss = build_loss(method, {"gamma": 0.99}, {"name": "pendulum"}, seed=0)
    upd = SoftUpdate(loss, tau=0.005)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3, fused=fused, foreach=None if fused else True)
    n = 10000
    g = torch.Generator().manual_seed(0)
    low, high = sim.state_bounds
    s = low + (high - low) * torch.rand(n, 2, generator=g)
    a = 4 * torch.rand(n, 1, generator=g) - 2
    s2 = sim.query(s, a)
    data = TensorDict({
        "observation": s, "action": a, ("next", "observation"): s2, ("next", "reward"): sim.reward(s, a, s2)[:, None],
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])

    def step():
        idx = torch.randint(0, n, (batch_size,))
        out = loss(data[idx])
        total = sum(out[k] for k in out.keys() if k.startswith("loss_"))
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        upd.step()

    for _ in range(5):
        step()
    t0 = time.perf_counter()
    for _ in range(updates):
        step()
    return updates / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--updates", type=int, default=30)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    out = {"threads": torch.get_num_threads()}
    for fused in (True, False):
        tag = "fused" if fused else "foreach"
        out[f"sac_b256_{tag}_ups"] = _sac(256, fused, args.updates)
        for robust in (False, True):
            for b in (100, 500):
                name = ("rfqi_tv" if robust else "fqi") + f"_b{b}_{tag}_ups"
                out[name] = _offline(robust, b, fused, args.updates)
    print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in out.items()}))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
