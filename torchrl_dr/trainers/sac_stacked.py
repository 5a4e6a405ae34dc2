"""S SAC runs trained together: the collection loop of ``train_sac`` around one :class:`StackedSAC`.

:func:`train_sac_stacked` is the stacked twin of :func:`torchrl_dr.trainers.sac.train_sac` with
``update_impl="lean"``: S runs, each with its own env (for the behaviour policy each seed has its
own learned model), its own replay buffer and its own random stream, collected in lock step
(init random steps, blocks of ``frames_per_batch`` steps, ``frames_per_batch * utd_ratio``
updates per block) with every run's update done by one :class:`StackedSAC` update.

Random numbers. Run s builds its networks as ``train_sac`` does after ``torch.manual_seed(seeds[s])``
(inside ``torch.random.fork_rng``: the caller's global generator is left as it was) and then
continues that global stream in its own ``torch.Generator``: the warm-up actions, the
exploration noise, the replay indices and the update noise ε₁, ε₂ are drawn from it in the
order ``train_sac`` draws them from the global one. The envs keep their own generators. So run s
draws the numbers of a sequential lean run with seed s; it is that run up to float rounding
(batched matmuls round differently, and acting goes through :meth:`StackedSAC.act` instead of
TorchRL's ``TanhNormal``), which a long training amplifies: the runs match sequential ones in
distribution, not bit for bit (tests/test_sac_stacked.py).

Checkpoints (``checkpoint_path``): networks, temperatures, optimiser, the runs' generators,
their replay buffers, their envs' current states and generators, the query counts and the
logging state, with :func:`torchrl_dr.checkpointing.save_atomic`; a killed run resumes
bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor
from torchrl.record.loggers import Logger

from torchrl_dr.checkpointing import load_checkpoint_dict, save_atomic, tensordict_from_plain, tensordict_to_plain
from torchrl_dr.loggers import rewind_logger
from torchrl_dr.trainers.sac import SAC_DEFAULTS, SACSettings, _env_dims, build_sac_loss
from torchrl_dr.trainers.sac_stacked_update import StackedSAC

__all__ = ["train_sac_stacked"]

#: the replay buffer's fields: (key in the env's tensordict, name in the buffer)
_FIELDS = (("observation", "observation"), ("action", "action"), (("next", "reward"), "reward"),
           (("next", "observation"), "next_observation"), (("next", "terminated"), "terminated"))


def _check_envs(envs: Sequence[EnvBase]) -> tuple[int, torch.Tensor, torch.Tensor]:
    dims = [_env_dims(env) for env in envs]
    obs_dim, low, high = dims[0]
    for s, (d, lo, hi) in enumerate(dims[1:], start=1):
        if d != obs_dim or not (torch.equal(lo, low) and torch.equal(hi, high)):
            raise ValueError(
                f"the stacked runs need envs of one shape: env {s} has observation dim {d} and action box "
                f"[{lo.tolist()}, {hi.tolist()}], expected env 0's {obs_dim} and [{low.tolist()}, {high.tolist()}]")
    return obs_dim, low, high


def train_sac_stacked(
    envs: Sequence[EnvBase],
    total_steps: int,
    settings: SACSettings = SAC_DEFAULTS,
    *,
    seeds: Sequence[int],
    progress: Callable[[str], None] | None = None,
    checkpoint_path: str | os.PathLike | None = None,
    loggers: Sequence[Logger | None] | None = None,
    **overrides: Any,
) -> list[tuple[ProbabilisticActor, dict[str, Any]]]:
    """Trains S SAC runs on ``envs`` (run s on ``envs[s]``, seeded ``seeds[s]``) with stacked updates.

    ``settings`` (and its ``overrides``) and the other arguments mean what they mean for
    :func:`torchrl_dr.trainers.sac.train_sac` (the same for every run); the runs act, store and
    learn as S ``train_sac(update_impl="lean")`` runs would (see the module docstring for the
    random streams). CPU only.

    Args:
        envs: one batch-unlocked TorchRL env per run, all with the same observation dimension
            and action box (reset with a batch of ``num_envs``).
        total_steps: transitions each run collects.
        settings: SAC's hyperparameters (:class:`~torchrl_dr.trainers.sac.SACSettings`), as for ``train_sac``.
        seeds: per run, the seed its networks and its random stream start from.
        progress: optional callable receiving a status line per 10 % of training.
        checkpoint_path: file for resumable checkpoints of all S runs (None: none); when it
            exists, training resumes from it (the envs' query counters are advanced by the
            queries made before the kill).
        loggers: None, or one TorchRL ``Logger`` (or None) per run; after each block of updates
            logger s receives run s's ``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``alpha`` (of
            the block's last update) and ``recent_return`` at step = environment steps, the keys
            ``train_sac``'s default path logs.
        **overrides: fields of :class:`~torchrl_dr.trainers.sac.SACSettings` replacing those of ``settings``.

    Returns:
        Per run, ``(actor, info)`` as ``train_sac`` returns them: the trained ``ProbabilisticActor``
        and ``{"updates", "update_s", "env_steps", "final_return"}``; ``update_s`` is the run's
        share (1 / S) of the time spent in the stacked updates.

    Raises:
        ValueError: no env, a seed or logger count other than the env count, envs of different
            shapes, a non-positive step count or batch size, or a checkpoint that is corrupt or
            was written with other settings.
        TypeError: an override that is not a field of :class:`~torchrl_dr.trainers.sac.SACSettings`.
    """
    cfg = settings.with_overrides(overrides)
    S = len(envs)
    if S == 0:
        raise ValueError("train_sac_stacked needs at least one env, got none")
    if len(seeds) != S:
        raise ValueError(f"need one seed per env: got {len(seeds)} seeds for {S} envs")
    if loggers is not None and len(loggers) != S:
        raise ValueError(f"need one logger (or None) per env: got {len(loggers)} loggers for {S} envs")
    if total_steps <= 0:
        raise ValueError(f"total_steps must be > 0, got {total_steps}")
    if not cfg.utd_ratio > 0:
        raise ValueError(f"utd_ratio must be > 0, got {cfg.utd_ratio}")
    obs_dim, low, high = _check_envs(envs)
    d_a = low.numel()

    actors, losses, gens = [], [], []
    with torch.random.fork_rng(devices=[]):
        for env, seed in zip(envs, seeds):
            torch.manual_seed(int(seed))
            actor, loss, _, _ = build_sac_loss(env, cfg.hidden, cfg.gamma)
            g = torch.Generator()
            g.set_state(torch.get_rng_state())  # run s goes on with its sequential run's global stream
            actors.append(actor)
            losses.append(loss)
            gens.append(g)
    stacked = StackedSAC.from_losses(losses, gens, gamma=cfg.gamma, tau=cfg.tau, lr=cfg.lr)

    cap = min(int(cfg.buffer_size), int(total_steps))
    buf: dict[str, torch.Tensor] | None = None  # [S, cap, ...], allocated at the first transition
    cursor = count = 0
    steps_per_block = max(1, math.ceil(cfg.frames_per_batch / cfg.num_envs))
    tds = [env.reset(TensorDict({}, batch_size=[cfg.num_envs])) for env in envs]
    steps = updates = 0
    update_s = 0.0
    ep_return = torch.zeros(S, cfg.num_envs)
    finished: list[list[float]] = [[] for _ in range(S)]
    next_report = 0.1
    sims = [getattr(env, "simulator", None) for env in envs]
    queries_at_start = [getattr(sim, "num_queries", 0) for sim in sims]
    record = {"total_steps": int(total_steps), **cfg.record(), "seeds": [int(s) for s in seeds]}
    if checkpoint_path is not None and Path(checkpoint_path).is_file():
        ck = load_checkpoint_dict(checkpoint_path, ("settings", "steps", "updates", "update_s", "ep_return", "finished",
                                                    "next_report", "tds", "stacked", "buffer", "cursor", "count",
                                                    "env_rng", "queries"), "stacked SAC checkpoint")
        if ck["settings"] != record:
            raise ValueError(f"stacked SAC checkpoint {checkpoint_path} was written with settings {ck['settings']}, "
                             f"expected {record}; delete it or use the original settings")
        stacked.load_full_state(ck["stacked"])
        buf = dict(ck["buffer"]) if ck["buffer"] is not None else None
        cursor, count = int(ck["cursor"]), int(ck["count"])
        tds = [tensordict_from_plain(t, f"td {s} of stacked SAC checkpoint {checkpoint_path}")
               for s, t in enumerate(ck["tds"])]
        steps, updates, update_s = int(ck["steps"]), int(ck["updates"]), float(ck["update_s"])
        ep_return, finished, next_report = ck["ep_return"], [list(f) for f in ck["finished"]], float(ck["next_report"])
        for s, (env, sim) in enumerate(zip(envs, sims)):
            if ck["env_rng"][s] is not None:
                env.rng.set_state(ck["env_rng"][s])
            if sim is not None:
                sim.num_queries += int(ck["queries"][s])
            queries_at_start[s] = getattr(sim, "num_queries", 0) - int(ck["queries"][s])
        for logger in loggers or []:  # a killed attempt's rows past the checkpoint are logged again
            rewind_logger(logger, steps)
    next_checkpoint = (steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    run_index = torch.arange(S)[:, None]
    while steps < total_steps:
        if checkpoint_path is not None and steps >= next_checkpoint:
            save_atomic({
                "settings": record, "steps": steps, "updates": updates, "update_s": update_s,
                "ep_return": ep_return, "finished": finished, "next_report": next_report,
                "tds": [tensordict_to_plain(td) for td in tds], "stacked": stacked.full_state(),
                "buffer": buf, "cursor": cursor, "count": count,
                "env_rng": [env.rng.get_state() if isinstance(getattr(env, "rng", None), torch.Generator) else None
                            for env in envs],
                "queries": [getattr(sim, "num_queries", 0) - q0 for sim, q0 in zip(sims, queries_at_start)],
            }, checkpoint_path)
            next_checkpoint += cfg.checkpoint_every
        for _ in range(steps_per_block):
            if steps >= total_steps:
                break
            if steps < cfg.init_random_steps:
                for td, g in zip(tds, gens):
                    td.set("action", low + (high - low) * torch.rand(cfg.num_envs, d_a, generator=g))
            else:
                acted = stacked.act(torch.stack([td.get("observation") for td in tds]))
                for s, td in enumerate(tds):
                    td.set("action", acted[s])
            slots = (cursor + torch.arange(cfg.num_envs)) % cap
            for s, env in enumerate(envs):
                td, next_td = env.step_and_maybe_reset(tds[s])
                if buf is None:
                    buf = {name: torch.zeros((S, cap, *td.get(key).shape[1:]), dtype=td.get(key).dtype)
                           for key, name in _FIELDS}
                for key, name in _FIELDS:
                    buf[name][s, slots] = td.get(key)
                ep_return[s] += td.get(("next", "reward")).reshape(cfg.num_envs).float()
                done = td.get(("next", "done")).reshape(cfg.num_envs)
                if done.any():
                    finished[s].extend(ep_return[s][done].tolist())
                    ep_return[s][done] = 0.0
                tds[s] = next_td
            cursor = (cursor + cfg.num_envs) % cap
            count = min(count + cfg.num_envs, cap)
            steps += cfg.num_envs
        if steps >= cfg.init_random_steps and count >= cfg.batch_size:
            n_up = max(1, round(steps_per_block * cfg.num_envs * cfg.utd_ratio))
            t0 = time.perf_counter()
            for _ in range(n_up):
                # TorchRL's RandomSampler: torch.randint(0, len(storage), (batch_size,)), per run
                idx = torch.stack([torch.randint(0, count, (cfg.batch_size,), generator=g) for g in gens])
                out = stacked.update(buf["observation"][run_index, idx], buf["action"][run_index, idx],
                                     buf["reward"][run_index, idx].reshape(S, cfg.batch_size),
                                     buf["next_observation"][run_index, idx],
                                     buf["terminated"][run_index, idx].reshape(S, cfg.batch_size))
            update_s += time.perf_counter() - t0
            updates += n_up
            if loggers is not None:
                for s, logger in enumerate(loggers):
                    if logger is None:
                        continue
                    scalars = {k: float(out[k][s]) for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha")}
                    recent = finished[s][-10:]
                    if recent:
                        scalars["recent_return"] = sum(recent) / len(recent)
                    for key, value in scalars.items():
                        logger.log_scalar(key, value, step=steps)
        if progress is not None and steps >= next_report * total_steps:
            means = [(sum(f[-10:]) / len(f[-10:])) if f else float("nan") for f in finished]
            progress(f"SAC {steps}/{total_steps} steps, {updates} updates, {S} stacked runs, recent returns "
                     + " ".join(f"{m:.1f}" for m in means))
            next_report += 0.1
    for logger in loggers or []:
        if logger is not None:
            logger.flush()
    stacked.write_back(losses)  # the acting actors share their losses' parameters
    results = []
    for s, actor in enumerate(actors):
        recent = finished[s][-10:]
        results.append((actor, {"updates": updates, "update_s": update_s / S, "env_steps": steps,
                                "final_return": (sum(recent) / len(recent)) if recent else None}))
    return results
