"""S robust actor-critics on learned models trained together, with one stacked update per step.

:func:`fit_actor_critics_stacked` is the stacked twin of :meth:`RobustActorCritic.fit
<torchrl_dr.planners.actor_critic.RobustActorCritic.fit>`: S runs that differ in the seed, the
learned model (one GP per seed), the radius, the divergence, the target (``nominal``,
``ksample``, ``tv_s``: the ``price`` rule's candidates) or gamma, but share the shapes and the
training schedule. Each run rolls its own episodes on its own planner's model, keeps its own
replay buffer and its own floor m = min_S V, and computes its own exact robust target over its
K atoms; the gradient updates of all S runs are one
:class:`~torchrl_dr.trainers.sac_stacked_update.StackedSAC` update (one batched matmul per layer),
the plain-tensor maths of ``SACLoss`` that
:class:`~torchrl_dr.planners.actor_critic.RobustSACLoss` runs per run.

Random numbers. Run s seeds two generators with its ``seed``, as the sequential fit seeds
torch's global generator and its start generator: the start generator draws the episodes'
s_0, and the run's stream draws what the sequential fit draws from the global one, in the same
order (warm-up actions, exploration noise, atom noise, minibatch indices, the update noise of
the target's next actions and of the actor loss, the floor's actions). Acting and the update
noise go through :class:`StackedSAC` (``randn`` per run) instead of TorchRL's ``TanhNormal``,
and batched matmuls round differently: run s matches a sequential fit with its seed in
distribution, not bit for bit (tests/test_actor_critic_stacked.py). The same seeds give the same
numbers, and a killed fit resumes bit-identically from its checkpoint.

Timing. ``ActorCriticHistory.seconds`` of each run is its share (1 / S) of the stacked fit's wall
time.

CPU only (the stacked update is the CPU path of :class:`StackedSAC`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from torchrl_dr.checkpointing import load_checkpoint_dict, save_atomic
from torchrl_dr.planners.actor_critic import ActorCriticHistory, RobustActorCritic
from torchrl_dr.trainers.sac_stacked_update import StackedSAC

__all__ = ["fit_actor_critics_stacked", "stack_signature"]

_DTYPE = torch.float64
_SCHEDULE = ("num_envs", "updates", "updates_per_round", "batch_size", "buffer_size", "init_random_transitions",
             "lr", "tau", "uniform_start_fraction", "floor_states", "floor_every", "log_every", "eval_episodes")


def _state_dim(ac: RobustActorCritic) -> int:
    return int(ac.planner._box[0].numel())


def _atom_count(ac: RobustActorCritic) -> int:
    target = ac.planner.target
    if ac.gain_randomization:
        return 1
    return 2 * _state_dim(ac) + 3 if target == "delta" else 3 if target == "gain" else int(ac.planner.num_samples)


def stack_signature(ac: RobustActorCritic) -> dict[str, Any]:
    """What S actor-critics stacked together must share: the schedule, the shapes and the boxes.

    The seed, the planner's model, radius, divergence, gamma and target may differ, as long as
    the number of next-state atoms is the same (``delta`` has 2 d_s + 3, ``gain`` 3, the others K).
    """
    p = ac.planner
    sig = {
        **{k: getattr(ac, k) for k in _SCHEDULE},
        "horizon": int(p.horizon), "state_dim": _state_dim(ac), "atoms": _atom_count(ac),
        "action_low": ac._a_low.tolist(), "action_high": ac._a_high.tolist(),
        "networks": {k: tuple(v.shape) for k, v in ac.loss.state_dict().items()},
    }
    for k in ("history", "gain_randomization"):  # named only when on (the signatures of earlier runs stay)
        if getattr(ac, k):
            sig[k] = True
    return sig


def _check(acs: Sequence[RobustActorCritic]) -> dict[str, Any]:
    if not acs:
        raise ValueError("fit_actor_critics_stacked needs at least one RobustActorCritic, got none")
    for s, ac in enumerate(acs):
        if not isinstance(ac, RobustActorCritic):
            raise ValueError(f"run {s} is a {type(ac).__name__}, expected a RobustActorCritic")
        if ac.device.type != "cpu":
            raise ValueError(f"run {s}'s planner lives on {ac.device}; the stacked actor-critic runs on the CPU")
    if len({id(ac.planner) for ac in acs}) != len(acs):
        raise ValueError("each stacked run needs a planner of its own (its projection counters and floor are per run)")
    sig = stack_signature(acs[0])
    for s, ac in enumerate(acs[1:], start=1):
        other = stack_signature(ac)
        diff = {k: (other[k], sig[k]) for k in sig if other[k] != sig[k]}
        if diff:
            raise ValueError("the stacked actor-critics must share their schedule and shapes; run "
                             f"{s} differs from run 0 in (run {s}, run 0): {diff}")
    return sig


def _capacity(ac: RobustActorCritic) -> int:
    """Transitions a fit stores at most (the buffer never needs more rows than it will receive)."""
    e = ac.num_envs
    warm = math.ceil(max(ac.init_random_transitions, ac.batch_size) / e) + 1
    rounds = math.ceil(ac.updates / ac.updates_per_round) + 1
    return min(ac.buffer_size, (warm + rounds) * e)


def fit_actor_critics_stacked(acs: Sequence[RobustActorCritic], checkpoint_path: Path | str | None = None,
                              checkpoint_every: int = 0,
                              log: Callable[[str], None] | None = None) -> list[ActorCriticHistory]:
    """Fits S robust actor-critics together (see the module docstring); resumable.

    On return every ``acs[s]`` holds its trained networks, alpha and floor, as after its own
    :meth:`~torchrl_dr.planners.actor_critic.RobustActorCritic.fit`: its ``policy()``,
    ``model_return()`` and ``state_dict()`` work as usual.

    Args:
        acs: unfitted actor-critics (as built, each on a planner of its own), sharing
            :func:`stack_signature`.
        checkpoint_path: file for resumable checkpoints of all runs (loaded first when it exists).
        checkpoint_every: updates between checkpoints (0 = never write one).
        log: optional line logger (one line per diagnostics row and run).

    Returns:
        One :class:`~torchrl_dr.planners.actor_critic.ActorCriticHistory` per run.

    Raises:
        ValueError: no run, a run off the CPU, two runs on one planner, runs whose schedule or
            shapes differ (naming the fields), a negative ``checkpoint_every``, or a checkpoint
            written for other runs.
    """
    sig = _check(acs)
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be >= 0, got {checkpoint_every}")
    S, ac0 = len(acs), acs[0]
    E, B, K = ac0.num_envs, ac0.batch_size, sig["atoms"]
    ds, da, do = sig["state_dim"], ac0._a_low.numel(), ac0.obs_dim
    low, high = ac0._a_low, ac0._a_high
    planners = [ac.planner for ac in acs]
    tv_runs = [s for s, p in enumerate(planners) if p.target == "tv_s"]
    streams = [torch.Generator().manual_seed(ac.seed) for ac in acs]  # what fit() draws from the global generator
    start_gens = [torch.Generator().manual_seed(ac.seed) for ac in acs]
    stacked = StackedSAC.from_losses([ac.loss for ac in acs], streams, gamma=[p.gamma for p in planners],
                                     tau=ac0.tau, lr=ac0.lr)
    cap = _capacity(ac0)
    buf = {"observation": torch.zeros(S, cap, do), "action": torch.zeros(S, cap, da),
           "next_observation": torch.zeros(S, cap, K, do), "reward": torch.zeros(S, cap, K)}
    cursor = count = 0
    hists = [ActorCriticHistory() for _ in acs]
    done_updates = transitions = 0
    envs = [ac._reset(E, g) for ac, g in zip(acs, start_gens)]  # per run: s [E, ds] (and its history, gains)
    t = torch.zeros(E, dtype=torch.long)  # every run steps in lock step
    settings = {"signature": {k: (list(v) if isinstance(v, tuple) else v) for k, v in sig.items() if k != "networks"},
                "seeds": [ac.seed for ac in acs], "targets": [p.target for p in planners]}
    path = Path(checkpoint_path) if checkpoint_path is not None else None
    if path is not None and path.exists():
        ck = load_checkpoint_dict(path, ("settings", "stacked", "buffer", "cursor", "count", "streams", "start_gens",
                                         "state", "t", "histories", "updates", "transitions", "floors"),
                                  "stacked actor-critic checkpoint")
        if ck["settings"] != settings:
            raise ValueError(f"stacked actor-critic checkpoint {path} was written for other runs "
                             f"({ck['settings']}), expected {settings}; delete it or use the original runs")
        stacked.load_full_state(ck["stacked"])
        n = ck["buffer"]["observation"].shape[1]
        for k, v in ck["buffer"].items():
            buf[k][:, :n] = v
        cursor, count = int(ck["cursor"]), int(ck["count"])
        for g, st in zip(streams, ck["streams"]):
            g.set_state(st)
        for g, st in zip(start_gens, ck["start_gens"]):
            g.set_state(st)
        t = ck["t"]
        for s, env in enumerate(envs):
            env["state"] = ck["state"][s]
            for k, v in ck.get("history_env", {}).items():
                env[k] = v[s]
        hists = [ActorCriticHistory(**h) for h in ck["histories"]]
        done_updates, transitions = int(ck["updates"]), int(ck["transitions"])
        for ac, f in zip(acs, ck["floors"]):
            ac.floor = float(f)
    floor_samples = None
    if tv_runs:
        floor_samples = torch.stack([
            ac.planner.state_sampler(ac.floor_states, torch.Generator().manual_seed(ac.seed + 1)).to(torch.float32)
            for ac in acs])

    def update_floors() -> None:
        v = stacked.soft_value(floor_samples, runs=tv_runs)  # [S, F]: draws from the tv_s runs' streams, as fit() does
        for s in tv_runs:
            acs[s].floor = float(v[s].min())

    run_index = torch.arange(S)[:, None]
    t0 = time.perf_counter()
    moved0 = [list(p._projected) for p in planners]
    with torch.random.fork_rng(devices=[]):  # nothing here touches the caller's global stream
        while done_updates < ac0.updates:
            obs = torch.stack([ac._observe(env) for ac, env in zip(acs, envs)])  # [S, E, do]
            if transitions < ac0.init_random_transitions:
                action = torch.stack([low + (high - low) * torch.rand(E, da, dtype=_DTYPE, generator=g)
                                      for g in streams])
            else:
                action = stacked.act(obs.float()).to(_DTYPE)
            atoms = [ac._atoms(env["state"], action[s], generator=streams[s], gain=env["gain"])
                     for s, (ac, env) in enumerate(zip(acs, envs))]
            slots = (cursor + torch.arange(E)) % cap
            buf["observation"][:, slots] = obs.float()
            buf["action"][:, slots] = action.float()
            buf["next_observation"][:, slots] = torch.stack([  # [S, E, K, do]
                ac._next_observations(env["state"], action[s], atoms[s][0]) for s, (ac, env) in enumerate(zip(acs, envs))
            ]).float()
            buf["reward"][:, slots] = torch.stack([a[1] for a in atoms]).float()
            cursor, count = (cursor + E) % cap, min(count + E, cap)
            transitions += E
            envs = [ac._advance(env, action[s], atoms[s][0][:, 0]) for s, (ac, env) in enumerate(zip(acs, envs))]
            t = t + 1
            over = t >= sig["horizon"]
            if over.any():
                envs = [ac._restart(env, over, ac._reset(E, g)) for ac, env, g in zip(acs, envs, start_gens)]
                t = torch.where(over, torch.zeros_like(t), t)
            if transitions < min(ac0.init_random_transitions, ac0.buffer_size) or count < B:
                continue
            for _ in range(ac0.updates_per_round):
                if tv_runs and done_updates % ac0.floor_every == 0:
                    update_floors()
                idx = torch.stack([torch.randint(0, count, (B,), generator=g) for g in streams])  # RandomSampler's draw
                obs, act = buf["observation"][run_index, idx], buf["action"][run_index, idx]
                nxt_b, rew = buf["next_observation"][run_index, idx].reshape(S, B * K, do), buf["reward"][run_index, idx]
                batches = [TensorDict({"observation": obs[s], "action": act[s]}, batch_size=[B]) for s in range(S)]

                def robust_target() -> torch.Tensor:  # [S, B]: each run's exact robust target over its atoms
                    values = stacked.soft_value(nxt_b).reshape(S, B, K)
                    return torch.stack([ac._target(rew[s], values[s], batches[s]) for s, ac in enumerate(acs)])

                stacked.update(obs, act, None, None, None, target=robust_target())
                done_updates += 1
                if done_updates % ac0.log_every == 0 or done_updates == ac0.updates:
                    target = robust_target()  # after the update, on the same batch, as fit() logs it
                    stacked.write_back([ac.loss for ac in acs])
                    for s, (ac, p, h) in enumerate(zip(acs, planners, hists)):
                        h.mean_value.append(float(target[s].mean()))
                        h.max_change.append(math.nan)
                        h.floor.append(ac.floor if p.target == "tv_s" else math.nan)
                        moved = (p._projected[0] - moved0[s][0], p._projected[1] - moved0[s][1])
                        h.projected_fraction.append(moved[0] / moved[1] if moved[1] else 0.0)
                        h.alpha.append(float(stacked.log_alpha[s].detach().exp()))
                        with torch.random.fork_rng(devices=[]):
                            h.model_return.append(ac.model_return())
                        moved0[s] = list(p._projected)
                        if log is not None:
                            log(f"actor-critic [{s + 1}/{S} stacked] {done_updates}/{ac0.updates}: target "
                                f"{h.mean_value[-1]:.3f}, alpha {h.alpha[-1]:.4f}, return on f_hat {h.model_return[-1]:.2f}")
                if (path is not None and checkpoint_every > 0 and done_updates % checkpoint_every == 0
                        and done_updates < ac0.updates):
                    seconds = (time.perf_counter() - t0) / S
                    t0 = time.perf_counter()
                    for h in hists:
                        h.seconds += seconds
                        h.updates = done_updates
                    save_atomic({
                        "settings": settings, "stacked": stacked.full_state(),
                        "buffer": {k: v[:, :count].clone() for k, v in buf.items()},
                        "cursor": cursor, "count": count, "streams": [g.get_state() for g in streams],
                        "start_gens": [g.get_state() for g in start_gens],
                        "state": torch.stack([env["state"] for env in envs]), "t": t,
                        **({"history_env": {k: torch.stack([env[k] for env in envs])
                                            for k in ("prev_state", "prev_action", "gain")}}
                           if any(ac.history or ac.gain_randomization for ac in acs) else {}),
                        "histories": [asdict(h) for h in hists], "updates": done_updates,
                        "transitions": transitions, "floors": [ac.floor for ac in acs],
                    }, path)
                if done_updates >= ac0.updates:
                    break
        if tv_runs:
            update_floors()
    stacked.write_back([ac.loss for ac in acs])
    seconds = (time.perf_counter() - t0) / S
    for h in hists:
        h.updates = done_updates
        h.seconds += seconds
    return hists
