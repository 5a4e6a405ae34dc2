"""The SAC training loop (TorchRL ``SACLoss``), resumable through the project's one checkpoint format.

SAC serves twice in the paper's pipeline: trained **on the learned model** f_hat_n it is the
behaviour policy that generates the offline data of MVR+RFQI / MVR+FQI; trained **on the true
simulator** P^o it is the SAC baseline and generates the data of RFQI / FQI. This module only
wires TorchRL's implementation to our environments (any batch-unlocked TorchRL env with
``observation`` / ``action`` / ``reward`` keys: ``SimulatorEnv`` or ``GPModelEnv``); it does
not re-implement SAC. The networks are :mod:`torchrl_dr.modules.sac`'s. S runs at once (a
stacked sweep): :func:`torchrl_dr.trainers.sac_stacked.train_sac_stacked`, this loop around
one stacked update.

Checkpoints are written with :func:`torchrl_dr.checkpointing.save_atomic` and read with
:func:`torchrl_dr.checkpointing.load_checkpoint_dict` (``weights_only`` loading, a sha256
integrity record beside the file), the format every trainer and stage of the project uses.

Random numbers: SAC exploration and replay sampling use torch's global generator (TorchRL's
``SACLoss`` and ``RandomSampler`` take no generator), so the callers seed it
(``torch.manual_seed``) at the start of each stage. On a CUDA ``device`` the actor samples from
the CUDA generator, whose state is checkpointed too.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import SACLoss, SoftUpdate
from torchrl.record.loggers import Logger

from torchrl_dr.checkpointing import load_checkpoint_dict, save_atomic, tensordict_from_plain, tensordict_to_plain, tensors_to
from torchrl_dr.data.keys import TRANSITION_KEYS
from torchrl_dr.loggers import rewind_logger
from torchrl_dr.modules.sac import make_sac_actor, make_sac_qvalue
from torchrl_dr.trainers.offline import make_adam
from torchrl_dr.trainers.sac_replay_log import replay_into

__all__ = ["train_sac", "build_sac_loss", "sac_loss_for_box", "UPDATE_IMPLS", "SACSettings", "SAC_DEFAULTS"]


@dataclass(frozen=True)
class SACSettings:
    """SAC's hyperparameters, the settings :func:`train_sac` and the stacked trainer
    (:func:`~torchrl_dr.trainers.sac_stacked.train_sac_stacked`) share; :data:`SAC_DEFAULTS` is the
    one home of their defaults (the ``behavior.sac`` config reads them too).

    Both trainers take one (``settings``) and keyword overrides of its fields
    (``train_sac(env, n, batch_size=64)``: :meth:`with_overrides`).

    Attributes:
        num_envs: parallel episodes.
        init_random_steps: random transitions before learning.
        frames_per_batch: transitions between update blocks (rounded up to ``num_envs``).
        utd_ratio: gradient updates per transition.
        batch_size, buffer_size, lr, hidden, gamma, tau: SAC's hyperparameters (``hidden``: the
            hidden layer widths of actor and critics, stored as a tuple of ints).
        checkpoint_every: environment steps between checkpoints.

    Raises:
        ValueError: a non-positive ``num_envs``, ``batch_size``, ``frames_per_batch`` or
            ``checkpoint_every``.
    """

    num_envs: int = 1
    init_random_steps: int = 100
    frames_per_batch: int = 50
    utd_ratio: float = 1.0
    batch_size: int = 256
    buffer_size: int = 1_000_000
    lr: float = 1e-3
    hidden: tuple[int, ...] = (256, 256)
    gamma: float = 0.99
    tau: float = 0.005
    checkpoint_every: int = 10_000

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name in ("num_envs", "batch_size", "frames_per_batch", "checkpoint_every"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @classmethod
    def of(cls, source: Any) -> "SACSettings":
        """The settings read from any object with these attributes (e.g. a ``behavior.sac`` config)."""
        return cls(**{f.name: getattr(source, f.name) for f in fields(cls)})

    def with_overrides(self, overrides: Mapping[str, Any]) -> "SACSettings":
        """These settings with some fields replaced.

        Raises:
            TypeError: a name that is not a field, naming it and the fields.
        """
        names = [f.name for f in fields(self)]
        unknown = sorted(set(overrides) - set(names))
        if unknown:
            raise TypeError(f"unknown SAC setting(s) {unknown}; expected fields of SACSettings: {names}")
        return replace(self, **overrides) if overrides else self

    def record(self) -> dict[str, Any]:
        """The settings as a checkpoint records them (plain numbers; ``checkpoint_every`` left out)."""
        return {"num_envs": int(self.num_envs), "init_random_steps": int(self.init_random_steps),
                "frames_per_batch": int(self.frames_per_batch), "utd_ratio": float(self.utd_ratio),
                "batch_size": int(self.batch_size), "buffer_size": int(self.buffer_size), "lr": float(self.lr),
                "hidden": list(self.hidden), "gamma": float(self.gamma), "tau": float(self.tau)}


SAC_DEFAULTS = SACSettings()

#: implementations of the SAC update (``update_impl``), the default first: TorchRL's ``SACLoss`` +
#: ``SoftUpdate``, or the lean hand-written update (CPU only).
UPDATE_IMPLS = ("sacloss", "lean")


def _env_dims(env: EnvBase) -> tuple[int, torch.Tensor, torch.Tensor]:
    obs_dim = env.observation_spec["observation"].shape[-1]
    spec = env.action_spec
    low = spec.space.low.reshape(-1, spec.shape[-1])[0]
    high = spec.space.high.reshape(-1, spec.shape[-1])[0]
    return obs_dim, low, high


def sac_loss_for_box(
    obs_dim: int, low: torch.Tensor, high: torch.Tensor, hidden: Sequence[int], gamma: float,
    device: str | torch.device = "cpu", action_spec: Bounded | None = None,
) -> tuple[ProbabilisticActor, SACLoss]:
    """SAC's actor π_φ and ``SACLoss`` (twin critics Q_θ1, Q_θ2, learned α) for an observation
    dimension and an action box, built as :func:`train_sac` builds them.

    The networks are initialised from torch's global generator (actor first, then the critic).

    Args:
        obs_dim: observation dimension.
        low: lower corner of the action box [d_a] (CPU).
        high: upper corner of the action box [d_a] (CPU).
        hidden: hidden layer widths of actor and critics.
        gamma: discount of the TD(0) value estimator.
        device: where the networks and the loss go.
        action_spec: the action spec the loss is given (default: ``Bounded(low, high)``).

    Returns:
        ``(actor, loss)``: the acting actor shares the loss's parameters.
    """
    device = torch.device(device)
    actor = make_sac_actor(obs_dim, low.to(device), high.to(device), hidden).to(device)
    qvalue = make_sac_qvalue(obs_dim, low.numel(), hidden).to(device)
    with torch.no_grad():
        probe = TensorDict({"observation": torch.zeros(1, obs_dim, device=device)}, [1], device=device)
        actor(probe)
        qvalue(probe)
    spec = action_spec if action_spec is not None else Bounded(low, high, shape=low.shape)
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=1.0, action_spec=spec)
    loss.make_value_estimator(gamma=gamma)
    loss.to(device)
    return actor, loss


def build_sac_loss(
    env: EnvBase, hidden: Sequence[int], gamma: float, device: str | torch.device = "cpu",
) -> tuple[ProbabilisticActor, SACLoss, torch.Tensor, torch.Tensor]:
    """SAC's actor and ``SACLoss`` for ``env``, built as :func:`train_sac` builds them
    (:func:`sac_loss_for_box` on the env's observation dimension and action box).

    Args:
        env: supplies the observation dimension and the action box.
        hidden: hidden layer widths of actor and critics.
        gamma: discount of the TD(0) value estimator.
        device: where the networks and the loss go.

    Returns:
        ``(actor, loss, low, high)``: the acting actor (it shares the loss's parameters) and the
        action box on the CPU.
    """
    obs_dim, low, high = _env_dims(env)
    spec = env.action_spec_unbatched if hasattr(env, "action_spec_unbatched") else env.action_spec
    actor, loss = sac_loss_for_box(obs_dim, low, high, hidden, gamma, device, action_spec=spec)
    return actor, loss, low, high


def train_sac(
    env: EnvBase,
    total_steps: int,
    settings: SACSettings = SAC_DEFAULTS,
    *,
    progress: Callable[[str], None] | None = None,
    checkpoint_path: str | os.PathLike | None = None,
    logger: Logger | None = None,
    update_impl: str = UPDATE_IMPLS[0],
    device: str | torch.device = "cpu",
    **overrides: Any,
) -> tuple[ProbabilisticActor, dict[str, Any]]:
    """Trains SAC (TorchRL ``SACLoss``, twin critics, learned temperature) on ``env``.

    Each environment step of each of the ``num_envs`` parallel episodes is one transition (on a
    ``SimulatorEnv`` one counted query). After ``init_random_steps`` uniformly random steps, each
    block of ``frames_per_batch`` steps is followed by ``frames_per_batch * utd_ratio``
    gradient updates (one update per step, as rl-baselines3-zoo's SAC, by default). TD(0)
    targets bootstrap through truncation at the horizon and stop at ``terminated``.

    Args:
        env: a batch-unlocked TorchRL env (reset with a batch of ``num_envs``).
        total_steps: transitions to collect in total.
        settings: SAC's hyperparameters (:class:`SACSettings`; ``checkpoint_every``: environment
            steps between checkpoints).
        progress: optional callable receiving a status line per 10 % of training.
        checkpoint_path: file for resumable checkpoints (None: none). When it exists, training
            resumes from it: networks, temperature, optimiser, replay buffer, the parallel
            episodes' current states, torch's global RNG and the env's generator, so a killed and
            resumed run ends bit-identical to an uninterrupted one. The simulator's query counter
            (``env.simulator.num_queries``) is advanced by the queries made before the kill.
            A compact checkpoint (:func:`torchrl_dr.trainers.sac_replay_log.compact_sac_checkpoint`,
            the buffer kept as its actions) resumes too: the buffer is rebuilt by replaying the
            actions on ``env`` and checked against the recorded digest; see that module.
        logger: optional TorchRL ``Logger`` (see :func:`torchrl_dr.loggers.make_logger`); after
            each block of updates it receives ``loss_actor``, ``loss_qvalue``, ``loss_alpha``,
            ``alpha`` and ``recent_return`` (mean of the last 10 finished episodes) at
            step = environment steps. On resume it is rewound to the checkpoint
            (:func:`torchrl_dr.loggers.rewind_logger`: a ``CSVLogger``'s rows past it are dropped).
        update_impl: ``"sacloss"`` (TorchRL's ``SACLoss`` + ``SoftUpdate``) or ``"lean"``
            (:class:`torchrl_dr.trainers.sac_stacked_update.StackedSAC` with one run: the same maths
            and the same draws of the global RNG as plain tensor code, ~1.8x the updates/s at
            Reacher sizes, benchmarks/bench_stacked.py; the weights are copied back into the
            actor after every update block).
        device: device of the networks, the loss, the optimiser and the update batches. The env
            stays where it is: observations go to ``device`` for acting and actions come back (an
            env on ``device``, e.g. the learned env on a GP there, is acted on directly). The
            replay buffer and the checkpoints hold CPU tensors whatever the devices.
            The random warm-up actions are drawn on the CPU either way. ``"cpu"`` keeps every
            checkpoint entry of earlier versions (a CPU run resumes their checkpoints); another
            device adds ``device`` to the checkpoint's settings and the CUDA generator's state.
        **overrides: fields of :class:`SACSettings` replacing those of ``settings``.

    Returns:
        ``(actor, info)``: the trained actor and ``{"updates", "update_s", "env_steps",
        "final_return"}`` (update_s: seconds spent in gradient updates), plus
        ``replay_regenerated`` (``{"transitions", "exact", "max_rel_sum_diff"}``) when the run
        resumed from a compact checkpoint.

    Raises:
        ValueError: on a non-positive step count or batch size, ``update_impl="lean"`` off the
            CPU, or a checkpoint that is corrupt or was written by a run with other settings.
        TypeError: an override that is not a field of :class:`SACSettings`.
    """
    cfg = settings.with_overrides(overrides)
    if update_impl not in UPDATE_IMPLS:
        raise ValueError(f"update_impl must be 'sacloss' or 'lean', got {update_impl!r}")
    device = torch.device(device)
    if update_impl == "lean" and device.type != "cpu":
        raise ValueError(f"update_impl='lean' runs on the CPU only, got device={str(device)!r}; use update_impl='sacloss'")
    if total_steps <= 0:
        raise ValueError(f"total_steps must be > 0, got {total_steps}")
    actor, loss, low, high = build_sac_loss(env, cfg.hidden, cfg.gamma, device)
    updater = SoftUpdate(loss, tau=cfg.tau)
    optim = make_adam(loss.parameters(), cfg.lr, "fused")
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(min(cfg.buffer_size, total_steps)), batch_size=cfg.batch_size)
    lean = None
    if update_impl == "lean":
        from torchrl_dr.trainers.sac_stacked_update import StackedSAC

        lean = StackedSAC.from_losses([loss], [torch.default_generator], gamma=cfg.gamma, tau=cfg.tau, lr=cfg.lr)

    steps_per_block = max(1, math.ceil(cfg.frames_per_batch / cfg.num_envs))
    td = env.reset(TensorDict({}, batch_size=[cfg.num_envs]))
    cpu = torch.device("cpu")
    env_device = td.device or cpu  # a learned env may step on the device of its model
    steps = updates = 0
    update_s = 0.0
    ep_return = torch.zeros(cfg.num_envs)
    finished: list[float] = []
    next_report = 0.1
    sim = getattr(env, "simulator", None)
    queries_at_start = getattr(sim, "num_queries", 0)
    record = {"total_steps": int(total_steps), **cfg.record()}
    if lean is not None:  # absent for SACLoss, so older checkpoints still resume
        record["update_impl"] = update_impl
    on_cuda = device.type == "cuda"
    regenerated = None  # how a compact checkpoint's buffer was rebuilt (sac_replay_log.replay_into), if one was
    if device.type != "cpu":  # absent on the CPU, so older checkpoints still resume
        record["device"] = str(device)
    if checkpoint_path is not None and Path(checkpoint_path).is_file():
        ck = load_checkpoint_dict(checkpoint_path, ("settings", "steps", "updates", "update_s", "ep_return", "finished",
                                                    "next_report", "td", "loss", "optim", "torch_rng", "env_rng",
                                                    "queries"), "SAC checkpoint")
        if "replay_buffer" not in ck and "replay_log" not in ck:
            raise ValueError(f"SAC checkpoint {checkpoint_path} holds neither 'replay_buffer' nor 'replay_log'; "
                             f"it holds {sorted(ck)}")
        if ck["settings"] != record:
            raise ValueError(f"SAC checkpoint {checkpoint_path} was written with settings {ck['settings']}, "
                             f"expected {record}; delete it or use the original settings")
        if "replay_log" in ck:  # a compact checkpoint (carried from another machine): replay its actions
            buffer_state, regenerated = replay_into(env, td, ck, rb.storage.max_size, cfg.batch_size, checkpoint_path)
        else:
            buffer_state, regenerated = ck["replay_buffer"], ck.get("replay_regenerated")
        loss.load_state_dict(ck["loss"])
        optim.load_state_dict(ck["optim"])
        if lean is not None:
            lean.load_full_state(ck["lean"])
        rb.load_state_dict(buffer_state)
        td = tensordict_from_plain(ck["td"], f"td of SAC checkpoint {checkpoint_path}")
        if env_device.type != "cpu":  # the checkpoint is device-free: the env's tensordict goes back to its device
            td = td.to(env_device)
        steps, updates, update_s = int(ck["steps"]), int(ck["updates"]), float(ck["update_s"])
        ep_return, finished, next_report = ck["ep_return"], list(ck["finished"]), float(ck["next_report"])
        torch.set_rng_state(ck["torch_rng"])
        if on_cuda:
            torch.cuda.set_rng_state(ck["cuda_rng"], device)
        if ck["env_rng"] is not None:
            env.rng.set_state(ck["env_rng"])
        if sim is not None:
            sim.num_queries += int(ck["queries"])
        queries_at_start = getattr(sim, "num_queries", 0) - int(ck["queries"])
        rewind_logger(logger, steps)  # a killed attempt's rows past the checkpoint are logged again
    next_checkpoint = (steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    while steps < total_steps:
        if checkpoint_path is not None and steps >= next_checkpoint:
            save_atomic(tensors_to({  # device-free (on the CPU: as it is)
                "settings": record, "steps": steps, "updates": updates, "update_s": update_s,
                "ep_return": ep_return, "finished": finished, "next_report": next_report, "td": tensordict_to_plain(td),
                "loss": loss.state_dict(), "optim": optim.state_dict(), "replay_buffer": rb.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "env_rng": env.rng.get_state() if isinstance(getattr(env, "rng", None), torch.Generator) else None,
                "queries": getattr(sim, "num_queries", 0) - queries_at_start,
                **({"lean": lean.full_state()} if lean is not None else {}),
                **({"cuda_rng": torch.cuda.get_rng_state(device)} if on_cuda else {}),
                **({"replay_regenerated": regenerated} if regenerated is not None else {}),
            }, "cpu"), checkpoint_path)
            next_checkpoint += cfg.checkpoint_every
        for _ in range(steps_per_block):
            if steps >= total_steps:
                break
            with torch.no_grad():
                if steps < cfg.init_random_steps:
                    # drawn on the CPU (torch's global generator, the same numbers on every device)
                    td.set("action", low + (high - low) * torch.rand(cfg.num_envs, low.numel()).to(low.device))
                elif (td.device or torch.device("cpu")) == device:
                    with set_exploration_type(ExplorationType.RANDOM):
                        actor(td)
                else:  # act on the device, step the env where it lives
                    with set_exploration_type(ExplorationType.RANDOM):
                        acted = actor(td.select("observation").to(device))
                    td.set("action", acted.get("action").to(td.device))
            td, next_td = env.step_and_maybe_reset(td)
            step_td = td.select(*TRANSITION_KEYS).to_tensordict()
            rb.extend(step_td if env_device.type == "cpu" else step_td.to(cpu))  # the buffer lives on the CPU
            ep_return += td.get(("next", "reward")).reshape(cfg.num_envs).float().to(cpu)
            done = td.get(("next", "done")).reshape(cfg.num_envs).to(cpu)
            if done.any():
                finished.extend(ep_return[done].tolist())
                ep_return[done] = 0.0
            td = next_td
            steps += cfg.num_envs
        if steps >= cfg.init_random_steps and len(rb) >= cfg.batch_size:
            n_up = max(1, round(steps_per_block * cfg.num_envs * cfg.utd_ratio))
            t0 = time.perf_counter()
            for _ in range(n_up):
                batch = rb.sample()
                if device.type != "cpu":
                    batch = batch.to(device)
                if lean is not None:
                    lean.update(batch["observation"][None], batch["action"][None],
                                batch["next", "reward"].reshape(1, -1), batch["next", "observation"][None],
                                batch["next", "terminated"].reshape(1, -1))
                    continue
                out = loss(batch)
                total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
                optim.zero_grad(set_to_none=True)
                total.backward()
                optim.step()
                updater.step()
            if lean is not None:
                lean.write_back([loss])  # the acting actor shares the loss's parameters
            update_s += time.perf_counter() - t0
            updates += n_up
            if logger is not None:
                recent = finished[-10:]
                # the lean path computes no loss TensorDict: only the returns are logged there
                scalars = {} if lean is not None else {
                    k: float(out[k].detach()) for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha") if k in out}
                if recent:
                    scalars["recent_return"] = sum(recent) / len(recent)
                for key, value in scalars.items():
                    logger.log_scalar(key, value, step=steps)
        if progress is not None and steps >= next_report * total_steps:
            recent = finished[-10:]
            progress(f"SAC {steps}/{total_steps} steps, {updates} updates, recent return "
                     f"{(sum(recent) / len(recent)) if recent else float('nan'):.1f}")
            next_report += 0.1
    if logger is not None:
        logger.flush()
    recent = finished[-10:]
    info = {"updates": updates, "update_s": update_s, "env_steps": steps,
            "final_return": (sum(recent) / len(recent)) if recent else None}
    if regenerated is not None:
        info["replay_regenerated"] = regenerated
    return actor, info
