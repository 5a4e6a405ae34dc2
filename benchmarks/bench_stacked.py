"""Updates/s of FQI, single-sample TV RFQI and SAC at Reacher sizes: project path, plain PyTorch, S stacked runs.

Everything is measured in one process, interleaved round by round (each round times every
variant for ``--min-time`` seconds; the median over ``--rounds`` rounds is reported), so the
ratios are side by side even on a shared machine. Sizes: Reacher (d_s = 8, d_a = 2); FQI / RFQI
with the pipeline's networks (VAE 750-750, actor and twin critic 400-300, dual 64-64, 10 target
candidates) at the Reacher batch 500 (conf/algo/reacher.yaml, ρ = 0.1 for RFQI); SAC 256-256 at
batch 256 (conf/behavior/sac.yaml).

Per algorithm:

* ``single``: one run through the project's own path (``OfflineTrainer.step`` on the loss of
  ``pipeline.stages.offline.build_loss``; SAC: ``SACLoss`` + fused Adam + ``SoftUpdate`` on replay-buffer
  samples, as ``trainers.sac.train_sac``);
* ``reference``: a plain-PyTorch (cleanrl / BCQ-author style) implementation of the same update,
  written below (separate ``nn.Linear`` layers, two critic modules, global RNG);
* ``stacked``: the per-run throughput with S runs stacked (``trainers.offline_stacked`` /
  ``trainers.sac_stacked_update``), S = 4, 8, counted as the stacking goal counts it: S × (stacked
  steps/s), i.e. run-updates per second (8 runs cost 8 / (this / single) of one run);
  ``lean_single`` is S = 1 (the lean single-run path);
* ``stacked_bf16`` (reported apart, *other* maths): S = 8 with bfloat16 autocast, for FQI /
  RFQI the losses' ``target_bf16`` (target candidates only), for SAC ``autocast_bf16`` (all
  matmuls of the loss, forward and backward);
* SAC also ``compile``: ``torch.compile`` (inductor, CPU) of the lean loss, with ``--compile``.

``setup`` holds the threads, load, sizes, a stacked-MLP backend comparison (batched matmuls vs
``torch.vmap`` over ``torch.func.functional_call``) and the extrapolated hours of Reacher's
paper-scale SAC (10^6 updates per run; environment steps not included).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/bench_stacked.py [--rounds 3] [--min-time 2] [--compile]``.
Prints one JSON object ``{"fqi", "rfqi_tv", "sac", "setup"}``.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import os
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_dr.modules.sac import make_sac_actor, make_sac_qvalue
from torchrl_dr.trainers.offline import make_adam
from torchrl_dr.envs import make_simulator
from torchrl_dr.modules import StackedMLP
from torchrl_dr.pipeline.stages.offline import build_loss
from torchrl_dr.trainers import OfflineTrainer
from torchrl_dr.trainers.offline_stacked import StackedOfflineTrainer
from torchrl_dr.trainers.sac_stacked_update import StackedSAC

OBS, ACT, N = 8, 2, 20000
STACKS = (1, 4, 8)


# ---------------------------------------------------------------------- timing
def _measure(variants: dict[str, Callable[[], None]], rounds: int, min_time: float) -> dict[str, float]:
    """Median calls/s of every variant over ``rounds`` interleaved rounds (each call warmed up once)."""
    for fn in variants.values():
        fn()
    rates: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            calls, t0 = 0, time.perf_counter()
            while True:
                fn()
                calls += 1
                el = time.perf_counter() - t0
                if el >= min_time:
                    break
            rates[name].append(calls / el)
    return {k: statistics.median(v) for k, v in rates.items()}


# ---------------------------------------------------------------------- data
def _reacher_data() -> TensorDict:
    sim = make_simulator("reacher")
    g = torch.Generator().manual_seed(0)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    s = lo + (hi - lo) * torch.rand(N, OBS, generator=g)
    a = alo + (ahi - alo) * torch.rand(N, ACT, generator=g)
    s2 = sim.query(s, a)
    r = sim.reward(s, a, s2)[:, None]
    z = torch.zeros(N, 1, dtype=torch.bool)
    return TensorDict({"observation": s.float(), "action": a.float(), ("next", "observation"): s2.float(),
                       ("next", "reward"): r.float(), ("next", "done"): z, ("next", "terminated"): z,
                       ("next", "truncated"): z}, [N])


def _buffer(data: TensorDict, batch: int) -> TensorDictReplayBuffer:
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(N), batch_size=batch)
    rb.extend(data)
    return rb


# ---------------------------------------------------------------------- plain-PyTorch references
def _lin(i: int, o: int) -> nn.Linear:
    return nn.Linear(i, o)


class _RefBCQ(nn.Module):
    """BCQ-author-style networks (separate layers, two critic modules), the pipeline's sizes."""

    def __init__(self, robust: bool) -> None:
        super().__init__()
        L = 2 * ACT
        self.e1, self.e2, self.head = _lin(OBS + ACT, 750), _lin(750, 750), _lin(750, 2 * L)
        self.d1, self.d2, self.d3 = _lin(OBS + L, 750), _lin(750, 750), _lin(750, ACT)
        self.actor = nn.Sequential(_lin(OBS + ACT, 400), nn.ReLU(), _lin(400, 300), nn.ReLU(), _lin(300, ACT))
        self.q1 = nn.Sequential(_lin(OBS + ACT, 400), nn.ReLU(), _lin(400, 300), nn.ReLU(), _lin(300, 1))
        self.q2 = nn.Sequential(_lin(OBS + ACT, 400), nn.ReLU(), _lin(400, 300), nn.ReLU(), _lin(300, 1))
        self.dual = nn.Sequential(_lin(OBS + ACT, 64), nn.ReLU(), _lin(64, 64), nn.ReLU(), _lin(64, 1)) if robust else None
        self.actor_t, self.q1_t, self.q2_t = (copy.deepcopy(m) for m in (self.actor, self.q1, self.q2))
        for p in [*self.actor_t.parameters(), *self.q1_t.parameters(), *self.q2_t.parameters()]:
            p.requires_grad_(False)

    def decode(self, s, z):
        return torch.tanh(self.d3(torch.relu(self.d2(torch.relu(self.d1(torch.cat([s, z], -1)))))))

    @staticmethod
    def perturb(net, s, a):
        return (a + 0.05 * torch.tanh(net(torch.cat([s, a], -1)))).clamp(-1, 1)


def _ref_offline(data: TensorDict, batch: int, robust: bool, rho: float) -> Callable[[], None]:
    sim = make_simulator("reacher")
    s_c, s_h = (sim.state_bounds[1] + sim.state_bounds[0]).float() / 2, (sim.state_bounds[1] - sim.state_bounds[0]).float() / 2
    r_min, r_max = sim.reward_bounds
    obs = (data["observation"] - s_c) / s_h
    nxt = (data["next", "observation"] - s_c) / s_h
    act = data["action"]  # box [-1, 1]
    rew = ((data["next", "reward"] - r_min) / (r_max - r_min)).squeeze(-1)
    alive = (~data["next", "terminated"].squeeze(-1)).float()
    torch.manual_seed(0)
    net = _RefBCQ(robust)
    opt = make_adam([p for p in net.parameters() if p.requires_grad], 1e-3, "fused")
    gamma, n_t, L = 0.99, 10, 2 * ACT
    live = [*net.actor.parameters(), *net.q1.parameters(), *net.q2.parameters()]
    target = [*net.actor_t.parameters(), *net.q1_t.parameters(), *net.q2_t.parameters()]

    def step() -> None:
        idx = torch.randint(0, N, (batch,))
        s, a, s2 = obs[idx], act[idx], nxt[idx]
        h = torch.relu(net.e2(torch.relu(net.e1(torch.cat([s, a], -1)))))
        mean, log_std = net.head(h).chunk(2, -1)
        std = log_std.clamp(-4, 15).exp()
        recon = net.decode(s, mean + std * torch.randn_like(std))
        loss = (recon - a).square().mean() + 0.5 * (-0.5 * (1 + std.square().log() - mean.square() - std.square()).mean())
        with torch.no_grad():
            rep = s2.repeat_interleave(n_t, 0)
            dec = net.decode(rep, torch.randn(rep.shape[0], L).clamp(-0.5, 0.5))
            a2 = net.perturb(net.actor_t, rep, dec)
            x2 = torch.cat([rep, a2], -1)
            q1, q2 = net.q1_t(x2), net.q2_t(x2)
            v = (0.75 * torch.min(q1, q2) + 0.25 * torch.max(q1, q2)).view(batch, n_t).max(-1).values
            y = rew[idx] + gamma * alive[idx] * v
            if robust:
                eta = 100.0 * net.dual(torch.cat([s, a], -1)).squeeze(-1)
                y_t = eta - (eta - y).clamp_min(0) - rho * (eta - y.min()).clamp_min(0)
            else:
                y_t = y
        x = torch.cat([s, a], -1)
        loss = loss + (net.q1(x).squeeze(-1) - y_t).square().mean() + (net.q2(x).squeeze(-1) - y_t).square().mean()
        with torch.no_grad():
            sampled = net.decode(s, torch.randn(batch, L).clamp(-0.5, 0.5))
        pert = net.perturb(net.actor, s, sampled)
        q_pi = torch.func.functional_call(net.q1, {k: v.detach() for k, v in net.q1.named_parameters()},
                                          (torch.cat([s, pert], -1),))
        loss = loss - q_pi.mean()
        if robust:
            eta = 100.0 * net.dual(x).squeeze(-1)
            loss = loss - (eta - (eta - y).clamp_min(0) - rho * (eta - y.min()).clamp_min(0)).mean() / 100.0
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(target, live, 0.005)

    return step


class _RefActor(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.fc1, self.fc2, self.out = _lin(OBS, 256), _lin(256, 256), _lin(256, 2 * ACT)
        self.bias = math.log(math.expm1(0.99))

    def forward(self, s):
        loc, raw = self.out(torch.relu(self.fc2(torch.relu(self.fc1(s))))).chunk(2, -1)
        scale = (nn.functional.softplus(raw + self.bias) + 0.01).clamp_min(1e-4)
        u = loc + scale * torch.randn_like(loc)
        a = torch.tanh(u)
        logp = (-((u - loc) ** 2) / (2 * scale**2) - scale.log() - 0.5 * math.log(2 * math.pi)
                - 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1)
        return a, logp


def _ref_sac(data: TensorDict, batch: int) -> Callable[[], None]:
    """cleanrl's sac_continuous_action update with TorchRL's parametrisation (one fused Adam)."""
    torch.manual_seed(0)
    actor = _RefActor()
    q = [nn.Sequential(_lin(OBS + ACT, 256), nn.ReLU(), _lin(256, 256), nn.ReLU(), _lin(256, 1)) for _ in range(2)]
    q_t = [copy.deepcopy(m).requires_grad_(False) for m in q]
    log_alpha = nn.Parameter(torch.zeros(()))
    opt = make_adam([*actor.parameters(), *q[0].parameters(), *q[1].parameters(), log_alpha], 1e-3, "fused")
    live, target = [*q[0].parameters(), *q[1].parameters()], [*q_t[0].parameters(), *q_t[1].parameters()]
    obs, act, nxt = data["observation"], data["action"], data["next", "observation"]
    rew, alive = data["next", "reward"].squeeze(-1), (~data["next", "terminated"].squeeze(-1)).float()

    def step() -> None:
        idx = torch.randint(0, N, (batch,))
        s, a, s2 = obs[idx], act[idx], nxt[idx]
        alpha = log_alpha.detach().exp()
        with torch.no_grad():
            a2, logp2 = actor(s2)
            x2 = torch.cat([s2, a2], -1)
            v = torch.min(q_t[0](x2), q_t[1](x2)).squeeze(-1) - alpha * logp2
            y = rew[idx] + 0.99 * alive[idx] * v
        x = torch.cat([s, a], -1)
        loss_q = ((q[0](x).squeeze(-1) - y) ** 2).mean() + ((q[1](x).squeeze(-1) - y) ** 2).mean()
        pi, logp = actor(s)
        xp = torch.cat([s, pi], -1)
        qp = torch.min(*(torch.func.functional_call(m, {k: p.detach() for k, p in m.named_parameters()}, (xp,))
                         for m in q)).squeeze(-1)
        loss = loss_q + (alpha * logp - qp).mean() + (-log_alpha * (logp.detach() - ACT)).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(target, live, 0.005)

    return step


# ---------------------------------------------------------------------- project paths
def _offline_variants(data: TensorDict, robust: bool, rho: float, batch: int) -> dict[str, Callable[[], None]]:
    method = {"robust": robust, "rho": rho, "divergence": "tv", "k_samples": 0}

    def loss(seed: int, bf16: bool = False):
        torch.manual_seed(seed)
        return build_loss(method, {"gamma": 0.99, "loss_kwargs": {"target_bf16": bf16}}, {"name": "reacher"}, seed=seed)

    trainer = OfflineTrainer(loss(0), _buffer(data, batch), total_updates=10**9, batch_size=batch,
                             progress_bar=False, seed=0)
    out = {"single": trainer.step, "reference": _ref_offline(data, batch, robust, rho)}
    for S in STACKS:
        out[f"vec{S}"] = StackedOfflineTrainer([loss(s) for s in range(S)], data, list(range(S)), batch_size=batch).step
    out["vec8_bf16"] = StackedOfflineTrainer([loss(s, True) for s in range(8)], data, list(range(8)), batch_size=batch).step
    return out


def _sac_loss(seed: int) -> SACLoss:
    torch.manual_seed(seed)
    lo, hi = -torch.ones(ACT), torch.ones(ACT)
    actor, qvalue = make_sac_actor(OBS, lo, hi, (256, 256)), make_sac_qvalue(OBS, ACT, (256, 256))
    with torch.no_grad():
        probe = TensorDict({"observation": torch.zeros(1, OBS)}, [1])
        actor(probe)
        qvalue(probe)
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=1.0,
                   action_spec=Bounded(lo, hi, shape=(ACT,)))
    loss.make_value_estimator(gamma=0.99)
    return loss


def _stacked_sac_step(sac: StackedSAC, data: TensorDict, batch: int, compiled: Callable | None = None) -> Callable[[], None]:
    obs, act, nxt = data["observation"], data["action"], data["next", "observation"]
    rew, term = data["next", "reward"].squeeze(-1), data["next", "terminated"].squeeze(-1)
    gens = [torch.Generator().manual_seed(100 + s) for s in range(sac.num_runs)]  # per-run samplers

    def step() -> None:
        idx = torch.stack([torch.randint(0, N, (batch,), generator=g) for g in gens])
        args = (obs[idx], act[idx], rew[idx], nxt[idx], term[idx])
        if compiled is None:
            sac.update(*args)
            return
        out = compiled(*args)
        total = (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).sum()
        sac.optimizer.zero_grad(set_to_none=True)
        total.backward()
        sac.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(sac.target_critic, list(sac.critic.parameters()), 0.005)

    return step


def _sac_variants(data: TensorDict, batch: int) -> dict[str, Callable[[], None]]:
    loss = _sac_loss(0)
    opt, upd, rb = make_adam(loss.parameters(), 1e-3, "fused"), SoftUpdate(loss, tau=0.005), _buffer(data, batch)

    def single() -> None:
        out = loss(rb.sample())
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        upd.step()

    out = {"single": single, "reference": _ref_sac(data, batch)}
    for S in STACKS:
        out[f"vec{S}"] = _stacked_sac_step(StackedSAC.from_losses([_sac_loss(s) for s in range(S)], list(range(S))), data, batch)
    bf16 = StackedSAC.from_losses([_sac_loss(s) for s in range(8)], list(range(8)), autocast_bf16=True)
    out["vec8_bf16"] = _stacked_sac_step(bf16, data, batch)
    return out


def _stacking_backends(S: int = 8, batch: int = 256, rounds: int = 3, min_time: float = 0.5) -> dict[str, float]:
    """ms per forward + backward of S stacked critic MLPs (10-256-256-1): baddbmm layers vs vmap."""
    torch.manual_seed(0)
    mlps = [nn.Sequential(_lin(OBS + ACT, 256), nn.ReLU(), _lin(256, 256), nn.ReLU(), _lin(256, 1)) for _ in range(S)]
    stacked = StackedMLP.from_modules(mlps)
    params, buffers = torch.func.stack_module_state(mlps)
    base = copy.deepcopy(mlps[0]).to("meta")
    x = torch.randn(S, batch, OBS + ACT)

    def call(p, b, xi):
        return torch.func.functional_call(base, (p, b), (xi,))

    vm = torch.func.vmap(call)

    def bmm() -> None:
        stacked(x).square().mean().backward()

    def vmap() -> None:
        vm(params, buffers, x).square().mean().backward()

    rates = _measure({"bmm": bmm, "vmap": vmap}, rounds, min_time)
    return {"bmm_ms": round(1e3 / rates["bmm"], 3), "vmap_ms": round(1e3 / rates["vmap"], 3),
            "faster": min(rates, key=lambda k: 1 / rates[k])}


def _entry(rates: dict[str, float]) -> dict[str, object]:
    single, ref = rates["single"], rates["reference"]
    vec = {str(S): round(rates[f"vec{S}"] * S, 3) for S in STACKS}  # per-run updates/s
    speedup8 = vec["8"] / single
    return {
        "single": round(single, 3), "reference": round(ref, 3), "stacked": {k: v for k, v in vec.items() if k != "1"},
        "lean_single": vec["1"], "stacked_8_speedup_vs_single": round(speedup8, 2),
        "goal_stacked_8_ge_3.2x": speedup8 >= 3.2,
        "single_ge_reference": single >= ref, "lean_single_ge_reference": vec["1"] >= ref,
        "stacked_bf16": {"8": round(rates["vec8_bf16"] * 8, 3)},
        "stacked_bf16_8_speedup_vs_single": round(rates["vec8_bf16"] * 8 / single, 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--min-time", type=float, default=2.0)
    p.add_argument("--offline-batch", type=int, default=500)
    p.add_argument("--sac-batch", type=int, default=256)
    p.add_argument("--compile", action="store_true", help="also time torch.compile (inductor) of the lean SAC loss")
    args = p.parse_args()
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # keep stdout to the one JSON object
    load_before = os.getloadavg()[0]
    t_start = time.perf_counter()
    data = _reacher_data()
    res: dict[str, object] = {}
    for key, robust, rho in (("fqi", False, 0.0), ("rfqi_tv", True, 0.1)):
        res[key] = _entry(_measure(_offline_variants(data, robust, rho, args.offline_batch), args.rounds, args.min_time))
        res[key]["batch"] = args.offline_batch
    variants = _sac_variants(data, args.sac_batch)
    compile_info: dict[str, object] = {"requested": args.compile}
    if args.compile:
        try:
            sac = StackedSAC.from_losses([_sac_loss(0)], [0])
            t0 = time.perf_counter()
            step = _stacked_sac_step(sac, data, args.sac_batch, compiled=torch.compile(sac.losses, backend="inductor"))
            step()
            step()
            compile_info["compile_s"] = round(time.perf_counter() - t0, 1)
            variants["compiled"] = step
        except Exception as err:  # noqa: BLE001 - reported, not fatal: compile is optional
            compile_info["error"] = f"{type(err).__name__}: {err}"[:300]
    rates = _measure(variants, args.rounds, args.min_time)
    sac = _entry(rates)
    sac["batch"] = args.sac_batch
    if "compiled" in rates:
        compile_info["lean_compiled_ups"] = round(rates["compiled"], 3)
        compile_info["faster_than_lean"] = rates["compiled"] > rates["vec1"]
    sac["compile"] = compile_info
    best_single = max(rates["single"], rates["vec1"])
    sac["kept_single_path"] = "lean (StackedSAC, S=1)" if rates["vec1"] >= rates["single"] else "SACLoss"
    res["sac"] = sac
    res["setup"] = {
        "torch_threads": torch.get_num_threads(), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cores": os.cpu_count(), "load_avg_1min_before_after": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "stacked_definition": "S x stacked steps/s (run-updates per second); each stacked step advances every run by one update",
        "rounds": args.rounds, "min_time_s": args.min_time, "reacher_dims": [OBS, ACT], "dataset": N,
        "stacking_backends_S8_sac_critic": _stacking_backends(),
        "paper_sac_1e6_updates_hours": {
            "sacloss_one_run_one_core": round(1e6 / rates["single"] / 3600, 2),
            "fastest_single_one_core": round(1e6 / best_single / 3600, 2),
            "stacked8_wall_8_runs_one_core": round(1e6 / rates["vec8"] / 3600, 2),
            "stacked8_per_run_amortised_2_cores": round(1e6 / rates["vec8"] / 3600 / 16, 2),
            "note": "gradient updates only (UTD 1, 10^6 steps); env steps excluded; 1 thread per process, "
                    "2 processes on the 2 cores for the amortised figure",
        },
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(res))


if __name__ == "__main__":
    main()
