"""Non-robust policies from TorchRL parts: SAC (``SACLoss``) and CEM MPC (``CEMPlanner``).

They serve twice in the paper's pipeline: trained or planning **on the learned model** f_hat_n
they are the behaviour policies that generate the offline data of MVR+RFQI / MVR+FQI; trained or
planning **on the true simulator** P^o they are the SAC / MPC baselines and generate the data of
RFQI / FQI. This module only wires TorchRL's implementations to our environments (any batch-
unlocked TorchRL env with ``observation`` / ``action`` / ``reward`` keys: ``SimulatorEnv`` or
``GPModelEnv``); it does not re-implement SAC or CEM.

Glossary (code name -> paper symbol):
    epsilon: random-action probability of the epsilon-greedy data rule.
    CEMPlanner(num_candidates, planning_horizon, top_k, optim_steps): iCEM's samples, horizon,
        elites and iterations (model queries per step = samples * iterations * horizon).

Random numbers: SAC exploration, replay sampling and CEM's action noise use torch's global
generator (TorchRL's ``SACLoss``, ``RandomSampler`` and ``CEMPlanner`` take no generator), so
the callers seed it (``torch.manual_seed``) at the start of each stage; the epsilon-greedy rule
takes an explicit ``torch.Generator``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, CEMPlanner, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate
from torchrl.record.loggers import Logger

from torchrl_dr.checkpointing import load_checkpoint_dict, save_atomic, tensordict_from_plain, tensordict_to_plain
from torchrl_dr.envs.torchrl_env import SimulatorEnv

__all__ = [
    "PlanningSimulatorEnv",
    "make_sac_actor",
    "make_sac_qvalue",
    "train_sac",
    "MPCPolicy",
    "EpsilonGreedy",
    "fused_adam",
]

TRANSITION_KEYS: tuple[Any, ...] = (
    "observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
    ("next", "terminated"), ("next", "truncated"),
)


def fused_adam(params: Sequence[torch.Tensor] | Any, lr: float) -> torch.optim.Adam:
    """Adam with torch's fused kernel (one kernel per step, not per tensor).

    The project's one Adam factory is :func:`torchrl_dr.trainers.offline.make_adam`; this name
    is kept for existing callers.

    Args:
        params: parameters (or parameter groups).
        lr: learning rate.

    Returns:
        ``make_adam(params, lr, "fused")``.
    """
    from torchrl_dr.trainers.offline import make_adam

    return make_adam(params, lr, "fused")


def make_sac_actor(obs_dim: int, action_low: torch.Tensor, action_high: torch.Tensor,
                   hidden: Sequence[int] = (256, 256)) -> ProbabilisticActor:
    """SAC's tanh-Gaussian actor pi(a | s) on the action box, as TorchRL's SAC example builds it.

    Args:
        obs_dim: state dimension d_s.
        action_low, action_high: the action box [d_a] (the tanh is rescaled to it).
        hidden: hidden layer widths.

    Returns:
        A ``ProbabilisticActor`` reading ``observation`` and writing ``action`` (the mode under
        ``ExplorationType.DETERMINISTIC``, a sample under ``RANDOM``).
    """
    action_dim = int(action_low.numel())
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=list(hidden), activation_class=nn.ReLU),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module=module,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_low.float(), "high": action_high.float(), "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )


def make_sac_qvalue(obs_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256)) -> ValueOperator:
    """SAC's critic Q(s, a): an MLP on [observation, action] writing ``state_action_value``."""
    net = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)
    return ValueOperator(module=net, in_keys=["observation", "action"])


def _env_dims(env: EnvBase) -> tuple[int, torch.Tensor, torch.Tensor]:
    obs_dim = env.observation_spec["observation"].shape[-1]
    spec = env.action_spec
    low = spec.space.low.reshape(-1, spec.shape[-1])[0]
    high = spec.space.high.reshape(-1, spec.shape[-1])[0]
    return obs_dim, low, high


def train_sac(
    env: EnvBase,
    total_steps: int,
    *,
    num_envs: int = 1,
    init_random_steps: int = 100,
    frames_per_batch: int = 50,
    utd_ratio: float = 1.0,
    batch_size: int = 256,
    buffer_size: int = 1_000_000,
    lr: float = 1e-3,
    hidden: Sequence[int] = (256, 256),
    gamma: float = 0.99,
    tau: float = 0.005,
    progress: Callable[[str], None] | None = None,
    checkpoint_path: str | os.PathLike | None = None,
    checkpoint_every: int = 10_000,
    logger: Logger | None = None,
    update_impl: str = "sacloss",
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
        num_envs: parallel episodes.
        init_random_steps: random transitions before learning.
        frames_per_batch: transitions between update blocks (rounded up to ``num_envs``).
        utd_ratio: gradient updates per transition.
        batch_size, buffer_size, lr, hidden, gamma, tau: SAC's hyperparameters.
        progress: optional callable receiving a status line per 10 % of training.
        checkpoint_path: file for resumable checkpoints (None: none). When it exists, training
            resumes from it: networks, temperature, optimiser, replay buffer, the parallel
            episodes' current states, torch's global RNG and the env's generator, so a killed and
            resumed run ends bit-identical to an uninterrupted one. The simulator's query counter
            (``env.simulator.num_queries``) is advanced by the queries made before the kill.
        checkpoint_every: environment steps between checkpoints (>= 1).
        logger: optional TorchRL ``Logger`` (see :func:`torchrl_dr.loggers.make_logger`); after
            each block of updates it receives ``loss_actor``, ``loss_qvalue``, ``loss_alpha``,
            ``alpha`` and ``recent_return`` (mean of the last 10 finished episodes) at
            step = environment steps.
        update_impl: ``"sacloss"`` (TorchRL's ``SACLoss`` + ``SoftUpdate``) or ``"lean"``
            (:class:`torchrl_dr.trainers.vectorized_sac.StackedSAC` with one run: the same maths
            and the same draws of the global RNG as plain tensor code, ~1.8x the updates/s at
            Reacher sizes, benchmarks/bench_vectorized.py; the weights are copied back into the
            actor after every update block).

    Returns:
        ``(actor, info)``: the trained actor and ``{"updates", "update_s", "env_steps",
        "final_return"}`` (update_s: seconds spent in gradient updates).

    Raises:
        ValueError: on a non-positive step count or batch size, or a checkpoint that is corrupt
            or was written by a run with other settings.
    """
    if update_impl not in ("sacloss", "lean"):
        raise ValueError(f"update_impl must be 'sacloss' or 'lean', got {update_impl!r}")
    for name, v in (("total_steps", total_steps), ("num_envs", num_envs), ("batch_size", batch_size),
                    ("frames_per_batch", frames_per_batch), ("checkpoint_every", checkpoint_every)):
        if v <= 0:
            raise ValueError(f"{name} must be > 0, got {v}")
    obs_dim, low, high = _env_dims(env)
    actor = make_sac_actor(obs_dim, low, high, hidden)
    qvalue = make_sac_qvalue(obs_dim, low.numel(), hidden)
    with torch.no_grad():
        probe = TensorDict({"observation": torch.zeros(1, obs_dim)}, [1])
        actor(probe)
        qvalue(probe)
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=1.0,
                   action_spec=env.action_spec_unbatched if hasattr(env, "action_spec_unbatched") else env.action_spec)
    loss.make_value_estimator(gamma=gamma)
    updater = SoftUpdate(loss, tau=tau)
    optim = fused_adam(loss.parameters(), lr)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(min(buffer_size, total_steps)), batch_size=batch_size)
    lean = None
    if update_impl == "lean":
        from torchrl_dr.trainers.vectorized_sac import StackedSAC

        lean = StackedSAC.from_losses([loss], [torch.default_generator], gamma=gamma, tau=tau, lr=lr)

    steps_per_block = max(1, math.ceil(frames_per_batch / num_envs))
    td = env.reset(TensorDict({}, batch_size=[num_envs]))
    steps = updates = 0
    update_s = 0.0
    ep_return = torch.zeros(num_envs)
    finished: list[float] = []
    next_report = 0.1
    sim = getattr(env, "simulator", None)
    queries_at_start = getattr(sim, "num_queries", 0)
    settings = {"total_steps": int(total_steps), "num_envs": int(num_envs), "init_random_steps": int(init_random_steps),
                "frames_per_batch": int(frames_per_batch), "utd_ratio": float(utd_ratio), "batch_size": int(batch_size),
                "buffer_size": int(buffer_size), "lr": float(lr), "hidden": [int(h) for h in hidden],
                "gamma": float(gamma), "tau": float(tau)}
    if lean is not None:  # absent for SACLoss, so older checkpoints still resume
        settings["update_impl"] = update_impl
    if checkpoint_path is not None and Path(checkpoint_path).is_file():
        ck = load_checkpoint_dict(checkpoint_path, ("settings", "steps", "updates", "update_s", "ep_return", "finished",
                                                    "next_report", "td", "loss", "optim", "replay_buffer",
                                                    "torch_rng", "env_rng", "queries"), "SAC checkpoint")
        if ck["settings"] != settings:
            raise ValueError(f"SAC checkpoint {checkpoint_path} was written with settings {ck['settings']}, "
                             f"expected {settings}; delete it or use the original settings")
        loss.load_state_dict(ck["loss"])
        optim.load_state_dict(ck["optim"])
        if lean is not None:
            lean.load_full_state(ck["lean"])
        rb.load_state_dict(ck["replay_buffer"])
        td = tensordict_from_plain(ck["td"], f"td of SAC checkpoint {checkpoint_path}")
        steps, updates, update_s = int(ck["steps"]), int(ck["updates"]), float(ck["update_s"])
        ep_return, finished, next_report = ck["ep_return"], list(ck["finished"]), float(ck["next_report"])
        torch.set_rng_state(ck["torch_rng"])
        if ck["env_rng"] is not None:
            env.rng.set_state(ck["env_rng"])
        if sim is not None:
            sim.num_queries += int(ck["queries"])
        queries_at_start = getattr(sim, "num_queries", 0) - int(ck["queries"])
    next_checkpoint = (steps // checkpoint_every + 1) * checkpoint_every
    while steps < total_steps:
        if checkpoint_path is not None and steps >= next_checkpoint:
            save_atomic({
                "settings": settings, "steps": steps, "updates": updates, "update_s": update_s,
                "ep_return": ep_return, "finished": finished, "next_report": next_report, "td": tensordict_to_plain(td),
                "loss": loss.state_dict(), "optim": optim.state_dict(), "replay_buffer": rb.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "env_rng": env.rng.get_state() if isinstance(getattr(env, "rng", None), torch.Generator) else None,
                "queries": getattr(sim, "num_queries", 0) - queries_at_start,
                **({"lean": lean.full_state()} if lean is not None else {}),
            }, checkpoint_path)
            next_checkpoint += checkpoint_every
        for _ in range(steps_per_block):
            if steps >= total_steps:
                break
            with torch.no_grad():
                if steps < init_random_steps:
                    td.set("action", low + (high - low) * torch.rand(num_envs, low.numel()))
                else:
                    with set_exploration_type(ExplorationType.RANDOM):
                        actor(td)
            td, next_td = env.step_and_maybe_reset(td)
            rb.extend(td.select(*TRANSITION_KEYS).to_tensordict())
            ep_return += td.get(("next", "reward")).reshape(num_envs).float()
            done = td.get(("next", "done")).reshape(num_envs)
            if done.any():
                finished.extend(ep_return[done].tolist())
                ep_return[done] = 0.0
            td = next_td
            steps += num_envs
        if steps >= init_random_steps and len(rb) >= batch_size:
            n_up = max(1, round(steps_per_block * num_envs * utd_ratio))
            t0 = time.perf_counter()
            for _ in range(n_up):
                batch = rb.sample()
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
    return actor, info


class PlanningSimulatorEnv(SimulatorEnv):
    """``SimulatorEnv`` for MPC rollouts that survive numerical divergence of the dynamics.

    CEM samples aggressive action sequences; from fast states an explicit-Euler system can
    leave floating-point range within the planning horizon. A candidate whose next state is
    non-finite is frozen at its last finite state and earns the reward lower bound
    ``sim.reward_bounds[0]`` (so CEM ranks it last) instead of aborting the whole plan.
    Every query still counts; :attr:`num_diverged` counts the frozen transitions.
    """

    num_diverged = 0

    def _step(self, tensordict):
        sim = self.simulator
        state = tensordict.get("observation")
        action = tensordict.get("action")
        nxt = sim.query(state, action, generator=self.rng)
        finite = torch.isfinite(nxt).all(-1)
        if not bool(finite.all()):
            self.num_diverged += int((~finite).sum())
            nxt = torch.where(finite.unsqueeze(-1), nxt, state.to(nxt.dtype))
        reward = sim.reward(state, action, nxt)
        reward = torch.where(finite, reward, torch.full_like(reward, float(sim.reward_bounds[0])))
        step_count = tensordict.get("step_count", None)
        if step_count is None:
            step_count = torch.zeros(*tensordict.batch_size, 1, dtype=torch.int64, device=self.device)
        step_count = step_count + 1
        return TensorDict(
            {"observation": nxt, "reward": reward.unsqueeze(-1), "step_count": step_count,
             **self._flags(step_count)},
            batch_size=tensordict.batch_size, device=self.device,
        )


class MPCPolicy(nn.Module):
    """CEM model-predictive control with TorchRL's ``CEMPlanner``, replanning every step.

    The planner rolls candidate action sequences out in ``env`` (the learned model for the
    behaviour policy, the true ``SimulatorEnv`` for the MPC baseline, whose queries are then
    counted by its simulator) and returns the first action of the elite mean.

    Args:
        env: batch-unlocked TorchRL env with ``batch_size=[]`` used for planning.
        num_candidates, planning_horizon, top_k, optim_steps: CEM's samples, horizon, elites
            and iterations.
    """

    def __init__(self, env: EnvBase, num_candidates: int = 30, planning_horizon: int = 15, top_k: int = 6,
                 optim_steps: int = 5) -> None:
        super().__init__()
        if not 0 < top_k <= num_candidates:
            raise ValueError(f"top_k must be in [1, num_candidates={num_candidates}], got {top_k}")
        if planning_horizon <= 0 or optim_steps <= 0:
            raise ValueError(
                f"planning_horizon and optim_steps must be > 0, got {planning_horizon} and {optim_steps}"
            )
        self.env = env
        self.planner = CEMPlanner(env, planning_horizon=planning_horizon, optim_steps=optim_steps,
                                  num_candidates=num_candidates, top_k=top_k)
        self.queries_per_step = num_candidates * optim_steps * planning_horizon

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``action`` [B, d_a] planned from ``observation`` [B, d_s]."""
        obs = tensordict.get("observation")
        batch = tensordict.batch_size
        start = TensorDict(
            {"observation": obs, "step_count": torch.zeros(*batch, 1, dtype=torch.int64)}, batch_size=batch
        )
        action = self.planner.planning(start)
        tensordict.set("action", action.to(obs.dtype))
        return tensordict


class EpsilonGreedy(nn.Module):
    """The data rule of the paper: with probability epsilon a uniform action, else the policy's.

    Args:
        policy: TensorDict callable (``observation`` -> ``action``), run deterministically.
        action_low, action_high: the action box [d_a].
        epsilon: random-action probability in [0, 1].
        generator: generator of the coin flips and the uniform actions.
    """

    def __init__(self, policy: Callable[[TensorDictBase], TensorDictBase], action_low: torch.Tensor,
                 action_high: torch.Tensor, epsilon: float, generator: torch.Generator) -> None:
        super().__init__()
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be a probability in [0, 1], got {epsilon}")
        self.policy = policy
        self.low, self.high, self.epsilon, self.generator = action_low, action_high, float(epsilon), generator

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``action`` (epsilon-greedy) into ``tensordict``."""
        shape = (*tensordict.batch_size, self.low.numel())
        coin = torch.rand(tensordict.batch_size, generator=self.generator)
        uniform = self.low + (self.high - self.low) * torch.rand(shape, generator=self.generator)
        if self.epsilon < 1.0:
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                greedy = self.policy(tensordict.select("observation")).get("action")
        else:
            greedy = uniform
        action = torch.where((coin < self.epsilon).unsqueeze(-1), uniform.to(greedy.dtype), greedy)
        tensordict.set("action", action)
        return tensordict
