"""Per-run throughput of SAC, the planners' actor-critic and the offline losses at S = 1, 4, 8 stacked runs.

One invocation prints one JSON object: for each stage that a stacked sweep (``stack=[seed]``,
:func:`torchrl_dr.pipeline.runner.run_group`) can stack, the updates per second *per run* of the
project's single-run path and of S = 1, 4, 8 runs stacked, measured side by side in the same
interleaved rounds (each round times every variant of the stage for at least ``--min-time``
seconds; the median over ``--rounds`` rounds is reported, so the ratios hold on a loaded machine),
the ratios of S = 4 and 8 to S = 1 and to the single-run path, and a ``stack`` decision: stack
the stage when S = 8's per-run throughput is at least ``--margin`` (default 1.2) times the
single-run path's. ``stack_stages`` turns the decisions into the root config's
``stack_stages`` list (``offline`` when both offline losses stack).

Stages, at the published Reacher settings (``experiment=reacher`` composed from ``conf/``; d_s =
8, d_a = 2):

* ``sac`` (the behaviour SAC stages, ``stack_stages: sac``): 256-256 networks at batch 256
  (``behavior.sac``). ``single``: ``SACLoss`` + fused Adam + ``SoftUpdate`` on replay-buffer
  samples, as ``trainers.sac.train_sac`` (the default ``update_impl=sacloss``); ``S``: S runs in
  one :class:`~torchrl_dr.trainers.sac_stacked_update.StackedSAC` (S = 1: the lean single-run
  maths). Also ``reference`` (plain PyTorch, cleanrl style), ``stacked_bf16`` (S = 8 with
  bfloat16 autocast, other maths) and, with ``--compile``, ``torch.compile`` of the lean loss.
* ``actor_critic`` (the planners MVR+RFVI / MVR+FVI, ``stack_stages: planner``): Reacher's
  ``algo.mvr_rfvi`` (robust SAC on f_hat over the gain set, K atoms, history input, lean
  updates) on a ``--gp-points`` GP of the MuJoCo Reacher (random transitions, the pipeline's
  hyperparameters). One call is a whole fit of ``--ac-updates`` updates per run, with its model
  rollouts, its warm-up (``--ac-warmup`` random transitions) and one evaluation on f_hat at the
  end (``--ac-episodes``, the preset's ``price_episodes``). ``single``:
  ``planners.build.fit_planner`` (one run, the project's path: lean, as the preset sets it); ``S``: ``fit_planners_stacked`` (what a stacked sweep runs); ``reference``:
  ``fit_planner`` with ``update_impl=sacloss`` (TorchRL's ``SACLoss``, the schema's default).
* ``fqi`` and ``rfqi_tv`` (the offline stages, ``stack_stages: offline``): the pipeline's
  networks (VAE 750-750, actor and twin critic 400-300, dual 64-64, 10 target candidates) at
  Reacher's batch 500, RFQI with the single-sample TV target at rho = ``algo.rfqi.rho``.
  ``single``: ``OfflineTrainer.step`` on the loss of ``pipeline.stages.offline.build_loss``;
  ``S``: :class:`~torchrl_dr.trainers.offline_stacked.StackedOfflineTrainer`; ``reference``: plain
  PyTorch (BCQ-author style); ``stacked_bf16``: S = 8 with the losses' ``target_bf16``.

Per-run throughput at S is S x (stacked updates per second): each stacked update advances every
run by one update, so S runs cost S / (this / single) of one run's time.

``setup`` holds the threads, the load average before and after, torch, the cores, the settings,
a stacked-MLP backend comparison (batched matmuls vs ``torch.vmap``) and the extrapolated hours
of Reacher's paper-scale SAC (10^6 updates per run; environment steps not included).

Usage: ``python benchmarks/bench_stacked.py [--rounds 3] [--min-time 2] [--threads 1] [--compile]``;
the size flags (``--offline-batch``, ``--sac-batch``, ``--ac-updates``, ``--ac-warmup``,
``--gp-points``, ``--ac-episodes``, ``--dataset``) default to the published settings and exist to run the script at a
tiny scale in the tests.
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
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_dr.trainers.offline import make_adam
from torchrl_dr.envs import make_simulator
from torchrl_dr.modules import StackedMLP
from torchrl_dr.pipeline.stages.offline import build_loss
from torchrl_dr.trainers import OfflineTrainer
from torchrl_dr.trainers.offline_stacked import StackedOfflineTrainer
from torchrl_dr.trainers.sac import sac_loss_for_box
from torchrl_dr.trainers.sac_stacked_update import StackedSAC

OBS, ACT = 8, 2
N = 20000  # transitions of the offline / SAC benchmark data (--dataset)
STACKS = (1, 4, 8)
#: the pipeline's stage name (``stack_stages``) of each benchmarked stage
PIPELINE_STAGE = {"sac": "sac", "actor_critic": "planner", "fqi": "offline", "rfqi_tv": "offline"}
CONF = Path(__file__).resolve().parent.parent / "conf"


# ---------------------------------------------------------------------- timing
def _measure(variants: dict[str, Callable[[], None]], rounds: int, min_time: float,
             warmup: dict[str, Callable[[], None]] | None = None) -> dict[str, float]:
    """Median calls/s of every variant over ``rounds`` interleaved rounds (each warmed up once first,
    by ``warmup[name]`` where given, else by one call)."""
    for name, fn in variants.items():
        (warmup or {}).get(name, fn)()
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


def _reacher_config():
    """The composed ``experiment=reacher`` root config (the published Reacher settings)."""
    from hydra import compose, initialize_config_dir

    from torchrl_dr.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=reacher"])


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
def _offline_variants(data: TensorDict, robust: bool, rho: float, batch: int,
                      bf16: bool = True) -> dict[str, Callable[[], None]]:
    method = {"robust": robust, "rho": rho, "divergence": "tv", "k_samples": 0}

    def loss(seed: int, bf16: bool = False):
        torch.manual_seed(seed)
        return build_loss(method, {"gamma": 0.99, "loss_kwargs": {"target_bf16": bf16}}, {"name": "reacher"}, seed=seed)

    trainer = OfflineTrainer(loss(0), _buffer(data, batch), total_updates=10**9, batch_size=batch,
                             progress_bar=False, seed=0)
    out = {"single": trainer.step, "reference": _ref_offline(data, batch, robust, rho)}
    for S in STACKS:
        out[f"vec{S}"] = StackedOfflineTrainer([loss(s) for s in range(S)], data, list(range(S)), batch_size=batch).step
    if bf16:
        out["vec8_bf16"] = StackedOfflineTrainer([loss(s, True) for s in range(8)], data, list(range(8)),
                                                 batch_size=batch).step
    return out


def _sac_loss(seed: int) -> SACLoss:
    """The pipeline's SAC loss (``train_sac``'s build) for the benchmark's shapes."""
    torch.manual_seed(seed)
    return sac_loss_for_box(OBS, -torch.ones(ACT), torch.ones(ACT), (256, 256), 0.99)[1]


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


def _sac_variants(data: TensorDict, batch: int, bf16: bool = True) -> dict[str, Callable[[], None]]:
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
    if bf16:
        sac = StackedSAC.from_losses([_sac_loss(s) for s in range(8)], list(range(8)), autocast_bf16=True)
        out["vec8_bf16"] = _stacked_sac_step(sac, data, batch)
    return out


# ---------------------------------------------------------------------- the planners' actor-critic
def _reacher_gp(points: int):
    """A GP of the MuJoCo Reacher on ``points`` random transitions, the pipeline's hyperparameters."""
    from torchrl_dr.models import GPDynamicsModel

    sim = make_simulator("reacher")
    gp = GPDynamicsModel.from_simulator(sim)
    g = torch.Generator().manual_seed(0)
    s = sim.sample_state_space(points, generator=g)
    lo, hi = sim.action_bounds
    a = lo + (hi - lo) * torch.rand(points, lo.numel(), generator=g, dtype=lo.dtype)
    gp.add_transitions(s, a, sim.query(s, a))
    return sim, gp


def _ac_settings(cfg: Any, updates: int, warmup: int, episodes: int | None = None) -> dict[str, Any]:
    """Reacher's ``algo.mvr_rfvi`` with ``updates`` updates, ``warmup`` random transitions, one
    evaluation on f_hat (at the end; ``episodes`` episodes, None: the preset's) and no checkpoint."""
    from omegaconf import OmegaConf

    s = OmegaConf.to_container(cfg.algo.mvr_rfvi, resolve=True)
    if episodes is not None:
        s["price_episodes"] = episodes
    s["actor_critic"].update(updates=updates, init_random_transitions=warmup, log_every=updates, checkpoint_every=0)
    return s


def _ac_variants(gp: Any, sim: Any, settings: dict[str, Any]) -> dict[str, Callable[[], None]]:
    """One call: a whole fit (per run) of the planner of ``settings``, by each path."""
    from torchrl_dr.planners.build import fit_planner, fit_planners_stacked

    sacloss = dict(settings, actor_critic=dict(settings["actor_critic"], update_impl="sacloss"))
    out: dict[str, Callable[[], None]] = {"single": lambda: fit_planner(gp, sim, settings, 0),
                                          "reference": lambda: fit_planner(gp, sim, sacloss, 0)}
    for S in STACKS:
        out[f"vec{S}"] = lambda S=S: fit_planners_stacked([gp] * S, [sim] * S, [settings] * S, list(range(S)))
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


def _entry(rates: dict[str, float], margin: float, per_call: int = 1) -> dict[str, Any]:
    """Per-run updates/s of ``rates`` (calls/s; a call is ``per_call`` updates per run) and the decision."""
    single = rates["single"] * per_call
    per_run = {str(S): rates[f"vec{S}"] * S * per_call for S in STACKS}
    vs_single = {S: v / single for S, v in per_run.items()}
    out: dict[str, Any] = {
        "per_run_updates_per_s": {"single": round(single, 3), **{S: round(v, 3) for S, v in per_run.items()}},
        "vs_S1": {S: round(per_run[S] / per_run["1"], 3) for S in ("4", "8")},
        "vs_single": {S: round(v, 3) for S, v in vs_single.items()},
        "stack": bool(vs_single["8"] >= margin),
        "reference_per_run_updates_per_s": round(rates["reference"] * per_call, 3),
    }
    if "vec8_bf16" in rates:
        bf16 = rates["vec8_bf16"] * 8 * per_call
        out["stacked_bf16"] = {"8": round(bf16, 3), "vs_single": round(bf16 / single, 3)}
    return out


def _sac_stage(data: TensorDict, batch: int, args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, float]]:
    variants = _sac_variants(data, batch, not args.skip_extras)
    compile_info: dict[str, Any] = {"requested": args.compile}
    if args.compile:
        try:
            sac = StackedSAC.from_losses([_sac_loss(0)], [0])
            t0 = time.perf_counter()
            step = _stacked_sac_step(sac, data, batch, compiled=torch.compile(sac.losses, backend="inductor"))
            step()
            step()
            compile_info["compile_s"] = round(time.perf_counter() - t0, 1)
            variants["compiled"] = step
        except Exception as err:  # noqa: BLE001 - reported, not fatal: compile is optional
            compile_info["error"] = f"{type(err).__name__}: {err}"[:300]
    rates = _measure(variants, args.rounds, args.min_time)
    entry = _entry(rates, args.margin)
    if "compiled" in rates:
        compile_info["lean_compiled_ups"] = round(rates["compiled"], 3)
        compile_info["faster_than_lean"] = rates["compiled"] > rates["vec1"]
    entry.update(batch=batch, single_path="SACLoss (behavior.sac.update_impl=sacloss)", compile=compile_info)
    return entry, rates


def main() -> None:
    global N
    cfg = _reacher_config()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--min-time", type=float, default=2.0, help="seconds each variant is timed per round")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--margin", type=float, default=1.2, help="stack a stage when S=8 per run >= margin x single")
    p.add_argument("--offline-batch", type=int, default=int(cfg.algo.fqi.batch_size))
    p.add_argument("--sac-batch", type=int, default=int(cfg.behavior.sac.batch_size))
    p.add_argument("--dataset", type=int, default=N, help="transitions the offline / SAC batches are drawn from")
    p.add_argument("--ac-updates", type=int, default=400, help="updates per run of one actor-critic fit")
    p.add_argument("--ac-warmup", type=int, default=512, help="random transitions before the actor acts")
    p.add_argument("--gp-points", type=int, default=2000, help="transitions of the Reacher GP")
    p.add_argument("--ac-episodes", type=int, default=int(cfg.algo.mvr_rfvi.price_episodes),
                   help="episodes of the evaluation on f_hat that ends each fit")
    p.add_argument("--skip-extras", action="store_true",
                   help="leave out the bfloat16 variants and the stacked-MLP backend comparison (tiny test runs)")
    p.add_argument("--compile", action="store_true", help="also time torch.compile (inductor) of the lean SAC loss")
    args = p.parse_args()
    for name in ("rounds", "threads", "offline_batch", "sac_batch", "dataset", "ac_updates", "gp_points",
                 "ac_episodes"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.min_time < 0 or args.ac_warmup < 0 or args.margin <= 0:
        raise SystemExit(f"--min-time and --ac-warmup must be >= 0 and --margin > 0, got {args.min_time}, "
                         f"{args.ac_warmup} and {args.margin}")
    from torchrl_dr.loggers import library_logs_to_stderr

    library_logs_to_stderr()
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # keep stdout to the one JSON object
    torch.set_num_threads(args.threads)
    N = args.dataset
    load_before = os.getloadavg()[0]
    t_start = time.perf_counter()
    data = _reacher_data()
    res: dict[str, Any] = {}
    res["sac"], sac_rates = _sac_stage(data, args.sac_batch, args)
    sim, gp = _reacher_gp(args.gp_points)
    settings = _ac_settings(cfg, args.ac_updates, args.ac_warmup, args.ac_episodes)
    warm = _ac_variants(gp, sim, _ac_settings(cfg, min(args.ac_updates, 4), min(args.ac_warmup, 64), 1))
    res["actor_critic"] = _entry(_measure(_ac_variants(gp, sim, settings), args.rounds, args.min_time, warm),
                                 args.margin, per_call=args.ac_updates)
    res["actor_critic"].update(single_path="fit_planner (actor_critic.update_impl=lean, as the preset)",
                               reference_path="fit_planner with update_impl=sacloss")
    rho = float(cfg.algo.rfqi.rho)
    for key, robust, r in (("fqi", False, 0.0), ("rfqi_tv", True, rho)):
        variants = _offline_variants(data, robust, r, args.offline_batch, not args.skip_extras)
        res[key] = _entry(_measure(variants, args.rounds, args.min_time), args.margin)
        res[key].update(batch=args.offline_batch, single_path="OfflineTrainer.step")
    res["stack_stages"] = [s for s in ("sac", "offline", "planner")
                           if all(res[k]["stack"] for k, v in PIPELINE_STAGE.items() if v == s)]
    ac = settings["actor_critic"]
    res["setup"] = {
        "torch_threads": torch.get_num_threads(), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cores": os.cpu_count(), "load_avg_1min_before_after": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "stacked_definition": "per run at S: S x stacked updates/s; each stacked update advances every run by one",
        "decision": f"stack = S=8 per-run updates/s >= {args.margin} x the single-run path's",
        "rounds": args.rounds, "min_time_s": args.min_time, "reacher_dims": [OBS, ACT], "dataset": N,
        "actor_critic": {"updates_per_fit": args.ac_updates, "warmup_transitions": args.ac_warmup,
                         "gp_points": args.gp_points, "eval_episodes": args.ac_episodes, "target": settings["target"],
                         "divergence": settings["divergence"], "rho": settings["rho"],
                         "num_samples": settings["num_samples"],
                         **{k: ac[k] for k in ("hidden", "batch_size", "num_envs", "updates_per_round", "update_impl",
                                               "history", "gain_randomization")}},
        "stacking_backends_S8_sac_critic": None if args.skip_extras else _stacking_backends(
            rounds=args.rounds, min_time=min(args.min_time, 0.5)),
        "paper_sac_1e6_updates_hours": {
            "sacloss_one_run_one_core": round(1e6 / sac_rates["single"] / 3600, 2),
            "lean_one_run_one_core": round(1e6 / sac_rates["vec1"] / 3600, 2),
            "stacked8_wall_8_runs_one_core": round(1e6 / sac_rates["vec8"] / 3600, 2),
            "note": "gradient updates only (UTD 1, 10^6 steps); env steps excluded; 1 thread",
        },
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(res))


if __name__ == "__main__":
    main()
