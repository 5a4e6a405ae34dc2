"""Robust soft actor-critic directly on the learned model (the planners' ``actor_critic`` route).

Beyond the paper. For multi-dimensional actions the one-step lookahead over an action grid and a
value fitted over uniform states of an 8-D box do not reach (Reacher), and CEM over short action
sequences cannot see far enough. This route trains a tanh-Gaussian actor and twin critics with
TorchRL's :class:`~torchrl.objectives.SACLoss` on transitions rolled on the learned nominal model
P_hat(s, a) = N(mu_n(s, a), Sigma) of a :class:`~torchrl_dr.planners.fvi.RobustFittedValueIteration`
(its model, reward map, state projection, radius and robust target), with the critic target
replaced by the exact robust target over K next-state atoms:

    s'_k = proj_S(mu_n(s, a) + Sigma^{1/2} z_k),  z_k ~ N(0, I),  k = 1..K   (stored with (s, a))
    V(s') = min_i Q_i^target(s', a') - alpha log pi(a' | s'),  a' ~ pi(. | s')
    y(s, a) = robust target of the atoms (r~(s, a, s'_k), V(s'_k)):
        ksample:  inf_{p : D(p || p_hat) <= rho} E_p[r~ + gamma V]        (KL / chi2 / TV, exact)
        tv_s:     E[r~] + gamma inf_{TV(p, p_hat) <= rho} E_p[V] on the atoms and m = min_S V
        delta:    min over the 2 ds + 3 rescalings d of the predicted change of r~ + gamma V(s'_d)
        gain:     min over the 3 actuator gains c of the action's effect of r~ + gamma V(s'_c)
        nominal:  E[r~ + gamma V]                                        (the non-robust control)

Adaptive variant (beyond the robust-MDP set; ``history`` and ``gain_randomization``). A Markov
policy cannot tell from (s) alone that its actions have stopped moving the system (a weaker
actuator, a stiff spring against it). With ``history=True`` actor and critics see the augmented
observation o_t = [s_t, a_(t-1), s_t - s_(t-1)] (the previous action and the last state change, the
change modulo 2 pi on angles; at t = 0, a_(-1) = a_0 and the change is 0). With
``gain_randomization=True`` (``gain`` target, a fixed radius) every model episode draws one actuator
gain c ~ U[1 - rho, 1 + rho] of the gain set and holds it, s' = proj_S(mu_n(s, a_0) + c (mu_n(s, a) -
mu_n(s, a_0))), and the critic target is the nominal one under the episode's gain (one atom):
domain randomisation over the gain set, so that a history policy learns to infer the gain and act
for it. The policy then reads ``observation``, ``prev_observation`` and ``prev_action``
(:data:`~torchrl_dr.data.keys.HISTORY_KEYS`), which the evaluation harness supplies.

Rewards are mapped to [0, 1] (the planner's ``reward01``) before any dual, as everywhere in the
planners; with the epistemic widening (``epistemic_beta`` > 0, ``ksample`` only) the atoms are drawn
from N(mu_n, Sigma + beta^2 sigma_n^2). The trajectory continues on the first atom (a draw of the
nominal model). The data never touch the true simulator.

Everything random runs on a private copy of torch's global generator seeded with ``seed``
(the SAC loss samples with it), saved in the checkpoints: a killed fit resumes bit-identically.

Device: the networks, the SAC loss, the replay buffer and the model rollouts live on the
planner's ``device`` (:meth:`RobustFittedValueIteration.to`, before the actor-critic is built).
The networks are initialised on the CPU and moved, and the model's draws (s_0, states over S,
random actions, next-state noise) come from CPU generators and are moved too; on CUDA the SAC
loss's own action samples come from the CUDA generator, which is forked, seeded and
checkpointed beside the CPU one. :meth:`RobustActorCritic.state_dict` and the checkpoints are
device-free (CPU tensors).

Glossary (code name -> symbol): ``num_samples``: K; ``gamma``: gamma; ``rho``: rho; ``floor``: m.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import SACLoss, SoftUpdate
from torchrl.objectives.sac import compute_rsample_log_prob

from torchrl_dr.angles import wrap_angle
from torchrl_dr.checkpointing import load_tensors, save_atomic, tensors_to
from torchrl_dr.data.keys import HISTORY_KEYS
from torchrl_dr.modules.sac import make_sac_actor, make_sac_qvalue
from torchrl_dr.objectives.functional import worst_case_expectation
from torchrl_dr.planners.fvi import RobustFittedValueIteration

__all__ = ["RobustSACLoss", "RobustActorCritic", "ActorCriticHistory"]

_DTYPE = torch.float64


def _fork_rng(device: torch.device):
    """``torch.random.fork_rng`` of the CPU generator and, on CUDA, of ``device``'s generator."""
    if device.type == "cuda":
        return torch.random.fork_rng(devices=[device])
    return torch.random.fork_rng(devices=[])


class RobustSACLoss(SACLoss):
    """TorchRL's SAC loss (v2: twin critics, learned alpha) with a robust critic target over K atoms.

    The batch holds ``observation`` [B, ds], ``action`` [B, da], and per transition K next-state
    atoms ``("next", "observation")`` [B, K, ds] with their rewards ``("next", "reward")`` [B, K]
    (in the units the target expects). The soft next value V(s'_k) of every atom is computed as
    SACLoss does (target critics, a fresh action of the actor, the entropy term); ``target_fn``
    then maps (rewards [B, K], values [B, K], batch) to the critic target [B]. The actor and alpha
    losses are SACLoss's own. The tasks have a fixed horizon (time limits are truncations), so no
    atom is terminal.

    Args:
        actor_network: the tanh-Gaussian actor (a ``ProbabilisticActor``).
        qvalue_network: the critic Q(s, a) (``state_action_value``), duplicated twice.
        target_fn: (rewards [B, K], next values [B, K], batch) -> targets [B].
        **kwargs: further :class:`~torchrl.objectives.SACLoss` arguments (``alpha_init``, ...).
    """

    def __init__(self, actor_network: ProbabilisticActor, qvalue_network: TensorDictModule,
                 target_fn: Callable[[torch.Tensor, torch.Tensor, TensorDict], torch.Tensor], **kwargs: Any) -> None:
        super().__init__(actor_network=actor_network, qvalue_network=qvalue_network, num_qvalue_nets=2,
                         loss_function="l2", delay_actor=False, delay_qvalue=True, **kwargs)
        self.target_fn = target_fn

    @torch.no_grad()
    def soft_value(self, observation: torch.Tensor) -> torch.Tensor:
        """V(s) = min_i Q_i^target(s, a) - alpha log pi(a | s), a ~ pi(. | s), for states [..., ds]."""
        td = TensorDict({"observation": observation}, batch_size=observation.shape[:-1])
        with set_exploration_type(ExplorationType.RANDOM), self.actor_network_params.to_module(
                self.actor_network, preserve_module_state=False):
            action, log_prob = compute_rsample_log_prob(self.actor_network.get_dist(td))
        td.set("action", action)
        q = self._vmap_qnetworkN0(td, self.target_qvalue_network_params).get("state_action_value").squeeze(-1)
        return (q - self._alpha * log_prob).min(0).values

    def _compute_target_v2(self, tensordict: TensorDict) -> torch.Tensor:
        with torch.no_grad():
            values = self.soft_value(tensordict.get(("next", "observation")))
            return self.target_fn(tensordict.get(("next", "reward")), values, tensordict)


@dataclass
class ActorCriticHistory:
    """Diagnostics of :meth:`RobustActorCritic.fit` (the fields the planner build reads, as FVI's).

    Attributes:
        mean_value: mean critic target per log row.
        max_change: unused (nan per row; FVI's field, kept for a common interface).
        floor: m = min_S V used by the targets per log row (``tv_s``; else nan).
        projected_fraction: fraction of next-state atoms moved onto the state box per log row.
        alpha: the entropy temperature per log row.
        model_return: mean return on f_hat (nominal mean, simulator reward units) per log row.
        updates: gradient updates done.
        seconds: wall time (summed over resumed segments).
    """

    mean_value: list[float] = field(default_factory=list)
    max_change: list[float] = field(default_factory=list)
    floor: list[float] = field(default_factory=list)
    projected_fraction: list[float] = field(default_factory=list)
    alpha: list[float] = field(default_factory=list)
    model_return: list[float] = field(default_factory=list)
    updates: int = 0
    seconds: float = 0.0


class _DeterministicActor(nn.Module):
    """observation -> the actor's mode (inside the action box), for evaluation."""

    def __init__(self, actor: ProbabilisticActor) -> None:
        super().__init__()
        self.actor = actor

    @torch.no_grad()
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Actions [..., da] (the observation's dtype and device), computed on the actor's device."""
        dev = next(self.actor.parameters()).device
        td = TensorDict({"observation": observation.to(dev, torch.float32)}, batch_size=observation.shape[:-1])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(td).get("action").to(observation.device, observation.dtype)


class _HistoryActor(nn.Module):
    """(observation, prev_observation, prev_action) -> the actor's mode (in the box), for evaluation.

    Its ``in_keys`` tell a TensorDict wrapper (and the evaluation harness) what it reads.
    """

    in_keys = ["observation", *HISTORY_KEYS]

    def __init__(self, actor: ProbabilisticActor, angle_dims: Sequence[int]) -> None:
        super().__init__()
        self.actor = _DeterministicActor(actor)
        self.angle_dims = list(angle_dims)

    @torch.no_grad()
    def forward(self, observation: torch.Tensor, prev_observation: torch.Tensor,
                prev_action: torch.Tensor) -> torch.Tensor:
        """Actions [..., da] (the observation's dtype and device)."""
        obs = history_observation(observation, prev_observation, prev_action.to(observation.dtype), self.angle_dims)
        return self.actor(obs)


def history_observation(state: torch.Tensor, prev_state: torch.Tensor, prev_action: torch.Tensor,
                        angle_dims: Sequence[int] = ()) -> torch.Tensor:
    """The augmented observation o_t = [s_t, a_(t-1), s_t - s_(t-1)] (the change wrapped on angle dims)."""
    change = state - prev_state
    if angle_dims:
        idx = list(angle_dims)
        change[..., idx] = wrap_angle(change[..., idx])
    return torch.cat([state, prev_action, change], -1)


class RobustActorCritic:
    """Robust SAC on the learned model of a planner (see the module docstring); seeded and resumable.

    Args:
        planner: supplies the model (``dynamics``, ``noise_std``, ``epistemic_std``), the reward map,
            the projection onto S, the samplers of s_0 and of S, gamma, the target, divergence,
            radius and K (``num_samples``). Its value function is not used.
        hidden: hidden widths of actor and critics.
        num_envs: episodes rolled on the model side by side.
        updates: gradient updates in all.
        updates_per_round: updates after each model step of the ``num_envs`` episodes.
        batch_size: minibatch size.
        buffer_size: replay capacity (transitions).
        init_random_transitions: transitions with uniform actions before the actor acts.
        lr: Adam learning rate (actor, critics, alpha).
        tau: Polyak coefficient of the target critics.
        uniform_start_fraction: probability that an episode starts from a state uniform over S
            instead of s_0 (coverage of states off the nominal path).
        floor_states: uniform states of S on which m = min_S V is estimated (``tv_s``).
        floor_every: updates between re-estimates of m (``tv_s``).
        log_every: updates between diagnostics rows (also the model-return evaluation).
        eval_episodes: episodes on f_hat per diagnostics row.
        seed: seed of everything random.
        history: actor and critics see [s, a_(t-1), s - s_(t-1)] (see the module docstring).
        gain_randomization: each model episode holds one gain c ~ U[1 - rho, 1 + rho] (``gain``
            target with a fixed radius; the critic target is then the nominal one under that gain).
    """

    def __init__(self, planner: RobustFittedValueIteration, *, hidden: Sequence[int] = (256, 256),
                 num_envs: int = 16, updates: int = 20000, updates_per_round: int = 4, batch_size: int = 256,
                 buffer_size: int = 1_000_000, init_random_transitions: int = 2000, lr: float = 3e-4,
                 tau: float = 0.005, uniform_start_fraction: float = 0.0, floor_states: int = 4096,
                 floor_every: int = 100, log_every: int = 1000, eval_episodes: int = 16, seed: int = 0,
                 history: bool = False, gain_randomization: bool = False) -> None:
        for name, v in (("num_envs", num_envs), ("updates", updates), ("updates_per_round", updates_per_round),
                        ("batch_size", batch_size), ("buffer_size", buffer_size), ("floor_states", floor_states),
                        ("floor_every", floor_every), ("log_every", log_every), ("eval_episodes", eval_episodes)):
            if int(v) < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        if init_random_transitions < 0:
            raise ValueError(f"init_random_transitions must be >= 0, got {init_random_transitions}")
        if not (lr > 0 and math.isfinite(lr)) or not 0 < tau <= 1:
            raise ValueError(f"need lr > 0 and tau in (0, 1], got lr={lr}, tau={tau}")
        if not 0.0 <= uniform_start_fraction <= 1.0:
            raise ValueError(f"uniform_start_fraction must lie in [0, 1], got {uniform_start_fraction}")
        if planner.target == "action":
            raise ValueError("target='action' needs the Q of every action of the set; the actor-critic route "
                             "supports targets ksample, tv_s, delta, gain and nominal")
        if planner.noise_atoms is not None:
            raise ValueError("the actor-critic route draws Gaussian atoms; a planner with fixed noise_atoms is not supported")
        if planner.initial_state_sampler is None or planner.horizon is None:
            raise ValueError("the actor-critic route needs the planner's initial_state_sampler and horizon")
        if gain_randomization:
            if planner.target != "gain":
                raise ValueError(f"gain_randomization draws an actuator gain of the gain set per episode; it needs "
                                 f"target='gain', got target={planner.target!r}")
            if callable(planner.rho):
                raise ValueError("gain_randomization needs a fixed radius (one gain interval [1 - rho, 1 + rho]), "
                                 "got a radius per (s, a) (radius_rule=calibrated)")
        if history and planner.target == "tv_s":
            raise ValueError("history=True is not supported with target='tv_s' (its floor m = min_S V is taken over "
                             "states without a history)")
        self.history, self.gain_randomization = bool(history), bool(gain_randomization)
        self.planner = planner
        self.num_envs, self.updates, self.updates_per_round = int(num_envs), int(updates), int(updates_per_round)
        self.batch_size, self.buffer_size = int(batch_size), int(buffer_size)
        self.init_random_transitions = int(init_random_transitions)
        self.lr, self.tau = float(lr), float(tau)
        self.uniform_start_fraction = float(uniform_start_fraction)
        self.floor_states, self.floor_every = int(floor_states), int(floor_every)
        self.log_every, self.eval_episodes = int(log_every), int(eval_episodes)
        self.seed = int(seed)
        #: where the networks, the loss and the replay buffer live: the planner's device
        self.device = planner.device
        low_s, high_s = (b.to(torch.float32) for b in planner._box[:2]) if planner._box is not None else (None, None)
        if low_s is None:
            raise ValueError("the actor-critic route needs the planner's state_bounds (the networks' box)")
        a_low, a_high = planner.actions.min(0).values, planner.actions.max(0).values
        self._a_low, self._a_high = a_low, a_high
        ds, da = low_s.numel(), int(a_low.numel())
        box = (low_s, high_s)
        if self.history:  # the networks' box: the state box, the action box, the scale of a model step
            scale = self._change_scale().to(low_s.device)
            box = (torch.cat([low_s, a_low.to(low_s), -scale]), torch.cat([high_s, a_high.to(low_s), scale]))
        #: width of what actor and critics see: d_s, or 2 d_s + d_a with ``history``
        self.obs_dim = int(box[0].numel())
        with _fork_rng(self.device):
            torch.manual_seed(self.seed)
            actor = make_sac_actor(self.obs_dim, a_low, a_high, hidden, state_box=box, angle_dims=planner.angle_dims)
            critic = make_sac_qvalue(self.obs_dim, da, hidden, state_box=box, angle_dims=planner.angle_dims)
            if self.device.type != "cpu":  # initialised on the CPU (the same weights everywhere), then moved
                actor, critic = actor.to(self.device), critic.to(self.device)
            spec = Bounded(low=a_low.float(), high=a_high.float(), shape=a_low.shape, dtype=torch.float32)
            self.loss = RobustSACLoss(actor, critic, self._target, action_spec=spec)
        self.loss.make_value_estimator(gamma=planner.gamma)
        if self.device.type != "cpu":
            self.loss.to(self.device)  # the loss's own buffers (alpha, target entropy, gamma) beside its networks
        self.target_updater = SoftUpdate(self.loss, tau=self.tau)
        self.optimizers = {
            "actor": torch.optim.Adam(list(self.loss.actor_network_params.flatten_keys().values()), lr=self.lr),
            "qvalue": torch.optim.Adam(list(self.loss.qvalue_network_params.flatten_keys().values()), lr=self.lr),
            "alpha": torch.optim.Adam([self.loss.log_alpha], lr=self.lr),
        }
        self.floor = 0.0
        self._floor_sample: torch.Tensor | None = None

    def _change_scale(self) -> torch.Tensor:
        """Per dim, the largest |mu_n(s, a) - s| over 4096 uniform (s, a) of the box (times 1 + rho
        under ``gain_randomization``): the scale of the state change the history networks see."""
        p = self.planner
        gen = torch.Generator().manual_seed(self.seed + 3)
        s = p.state_sampler(4096, gen).to(self.device, _DTYPE)
        u = torch.rand(4096, self._a_low.numel(), generator=gen, dtype=_DTYPE).to(self.device)
        a = self._a_low.to(self.device, _DTYPE) + (self._a_high - self._a_low).to(self.device, _DTYPE) * u
        with torch.no_grad():
            change = history_observation(p.dynamics(s, a).to(_DTYPE), s, a, p.angle_dims)[:, -s.shape[-1]:]
        grow = 1.0 + float(p.rho) if self.gain_randomization else 1.0
        return (change.abs().max(0).values * grow).clamp_min(1e-6).float()

    # ------------------------------------------------------------------ target
    def _target(self, reward: torch.Tensor, value: torch.Tensor, batch: TensorDict) -> torch.Tensor:
        p = self.planner
        r, v = reward.to(_DTYPE), value.to(_DTYPE)
        if p.target == "nominal" or self.gain_randomization:  # (the episode's own gain: one atom)
            return (r + p.gamma * v).mean(-1).float()
        if p.target in ("delta", "gain"):  # the atoms are the adversary's rescalings of the predicted change
            return (r + p.gamma * v).min(-1).values.float()
        rho = p.radius(batch.get("observation").to(_DTYPE), batch.get("action").to(_DTYPE))
        if p.target == "ksample":
            return worst_case_expectation(r + p.gamma * v, rho, p.divergence).float()
        k, dev = v.shape[-1], v.device  # tv_s: mass rho moves onto the minimiser of V over S (nominal weight 0)
        w = torch.cat([torch.full((k,), 1.0 / k, dtype=_DTYPE, device=dev), torch.zeros(1, dtype=_DTYPE, device=dev)])
        atoms = torch.cat([v, torch.full((*v.shape[:-1], 1), self.floor, dtype=_DTYPE, device=dev)], -1)
        return (r.mean(-1) + p.gamma * worst_case_expectation(atoms, rho, "tv", weights=w)).float()

    def _update_floor(self) -> None:
        if self._floor_sample is None:
            gen = torch.Generator().manual_seed(self.seed + 1)
            self._floor_sample = self.planner.state_sampler(self.floor_states, gen).to(self.device, torch.float32)
        self.floor = float(self.loss.soft_value(self._floor_sample).min())

    # ------------------------------------------------------------------ model
    def _atoms(self, s: torch.Tensor, a: torch.Tensor, generator: torch.Generator | None = None,
               gain: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-state atoms [E, K, ds] of the nominal (or epistemic) model and their rewards [E, K].

        K = ``num_samples`` Gaussian atoms, the 2 ds + 3 rescalings of the predicted change (``delta``),
        the 3 actuator gains of the action's effect (``gain``), or under ``gain_randomization`` the
        one atom of each episode's ``gain`` [E].
        The Gaussian noise comes from ``generator`` (default: torch's global generator, on the CPU).
        """
        p = self.planner
        ds = s.shape[-1]
        std = p.noise_std.expand(ds)
        if p.epistemic_beta > 0:
            mean, sig_n = p.epistemic_std(s, a, return_mean=True)
            mean = mean.to(_DTYPE)
            std = torch.sqrt(std**2 + p.epistemic_beta**2 * sig_n.to(_DTYPE) ** 2)[:, None, :]
        else:
            mean = p.dynamics(s, a).to(_DTYPE)
        if self.gain_randomization:
            passive = p.dynamics(s, p.passive_action.expand(*s.shape[:-1], -1)).to(_DTYPE)
            nxt = p.scaled_step(passive, mean, gain.to(self.device, _DTYPE)[:, None])[:, None, :]  # [E, 1, ds]
        elif p.target == "delta":
            nxt = p.delta_atoms(s, mean, p.radius(s, a))  # [E, 2 ds + 3, ds], no noise
        elif p.target == "gain":
            nxt = p.gain_atoms(s, mean, p.radius(s, a))  # [E, 3, ds], no noise
        else:
            z = torch.randn(s.shape[0], p.num_samples, ds, dtype=_DTYPE, generator=generator).to(self.device)  # CPU
            nxt = p.project(mean[:, None, :] + std * z)
        k = nxt.shape[1]
        r = p.reward01(s[:, None].expand(-1, k, -1), a[:, None].expand(-1, k, -1), nxt)
        return nxt, r

    def _starts(self, n: int, gen: torch.Generator) -> torch.Tensor:
        s0 = self.planner.initial_state_sampler(n, gen).to(self.device, _DTYPE)
        if self.uniform_start_fraction > 0:
            coin = (torch.rand(n, generator=gen, dtype=_DTYPE) < self.uniform_start_fraction).to(self.device)
            s0 = torch.where(coin[:, None], self.planner.state_sampler(n, gen).to(self.device, _DTYPE), s0)
        return s0

    # ------------------------------------------------------------------ episodes on the model
    def _reset(self, n: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """n fresh model episodes: s_0 (and the start of a history, and each episode's gain)."""
        s0 = self._starts(n, gen)
        gain = torch.ones(n, dtype=_DTYPE, device=self.device)
        if self.gain_randomization:
            rho = float(self.planner.rho)
            gain = (1.0 - rho + 2.0 * rho * torch.rand(n, generator=gen, dtype=_DTYPE)).to(self.device)
        a0 = self.planner.passive_action.to(self.device, _DTYPE).expand(n, -1).clone()
        return {"state": s0, "prev_state": s0.clone(), "prev_action": a0, "gain": gain}

    def _observe(self, env: dict[str, torch.Tensor]) -> torch.Tensor:
        """What the networks see of the episodes ``env``: s, or [s, a_(t-1), s - s_(t-1)]."""
        if not self.history:
            return env["state"]
        return history_observation(env["state"], env["prev_state"], env["prev_action"], self.planner.angle_dims)

    def _next_observations(self, s: torch.Tensor, a: torch.Tensor, nxt: torch.Tensor) -> torch.Tensor:
        """What the networks see at the next-state atoms nxt [E, K, ds] after (s, a)."""
        if not self.history:
            return nxt
        k = nxt.shape[1]
        return history_observation(nxt, s[:, None].expand(-1, k, -1), a[:, None].expand(-1, k, -1),
                                   self.planner.angle_dims)

    @staticmethod
    def _advance(env: dict[str, torch.Tensor], action: torch.Tensor, nxt: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"state": nxt, "prev_state": env["state"], "prev_action": action, "gain": env["gain"]}

    @staticmethod
    def _restart(env: dict[str, torch.Tensor], over: torch.Tensor,
                 fresh: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: torch.where(over.reshape(*over.shape, *([1] * (v.dim() - over.dim()))), fresh[k], v)
                for k, v in env.items()}

    def policy(self) -> nn.Module:
        """The deterministic acting policy, in the box: observation [..., ds] -> action [..., da], or
        with ``history`` (observation, prev_observation, prev_action) -> action (``in_keys`` says which)."""
        if self.history:
            return _HistoryActor(self.loss.actor_network, self.planner.angle_dims)
        return _DeterministicActor(self.loss.actor_network)

    def model_return(self, episodes: int | None = None, seed: int | None = None) -> float:
        """Mean return on f_hat (nominal mean model, simulator reward units) of the deterministic policy."""
        n = self.eval_episodes if episodes is None else int(episodes)
        gen = torch.Generator().manual_seed(self.seed + 2 if seed is None else int(seed))
        init = self.planner.initial_state_sampler(n, gen).to(self.device, _DTYPE)
        _, ret = self.planner.rollout(self.policy(), init, int(self.planner.horizon))
        return float(ret.mean())

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """The learned networks and alpha (tensors only, on the CPU): what acting and a rebuild need."""
        return tensors_to({"loss": dict(self.loss.state_dict()), "floor": self.floor}, "cpu")

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict` (saved on any device) into the networks where they live."""
        self.loss.load_state_dict(state["loss"])
        self.floor = float(state["floor"])

    # ------------------------------------------------------------------ fit
    def fit(self, checkpoint_path: Path | str | None = None, checkpoint_every: int = 0,
            log: Callable[[str], None] | None = None) -> ActorCriticHistory:
        """Trains actor and critics on model rollouts (resumable).

        Args:
            checkpoint_path: file for resumable checkpoints (loaded first when it exists: the fit
                continues bit-identically from the saved update).
            checkpoint_every: updates between checkpoints (0 = never write one).
            log: optional line logger (one line per diagnostics row).

        Returns:
            An :class:`ActorCriticHistory`.
        """
        p = self.planner
        # the buffer stays on the CPU (its sample indices come from the CPU generator on every
        # device); transitions go to it from the device and minibatches come back
        rb = ReplayBuffer(storage=LazyTensorStorage(self.buffer_size), sampler=RandomSampler(),
                          batch_size=self.batch_size)
        off_cpu = self.device.type != "cpu"
        gen = torch.Generator().manual_seed(self.seed)
        hist, done_updates, transitions = ActorCriticHistory(), 0, 0
        path = Path(checkpoint_path) if checkpoint_path is not None else None
        on_cuda = self.device.type == "cuda"
        with _fork_rng(self.device):
            torch.manual_seed(self.seed)
            env = self._reset(self.num_envs, gen)
            t = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
            if path is not None and path.exists():
                ck = load_tensors(path, what="actor-critic checkpoint")
                self.loss.load_state_dict(ck["loss"])
                for k, opt in self.optimizers.items():
                    opt.load_state_dict(ck["optim"][k])
                rb.extend(TensorDict.from_dict(ck["buffer"], auto_batch_size=False,
                                               batch_size=[ck["buffer_len"]]))
                rb.storage._len, rb.writer._cursor = int(ck["buffer_len"]), int(ck["cursor"])
                gen.set_state(ck["generator"])
                torch.set_rng_state(ck["torch_rng"])
                if on_cuda and "cuda_rng" in ck:
                    torch.cuda.set_rng_state(ck["cuda_rng"], self.device)
                state, t = ck["env_state"].to(self.device), ck["env_t"].to(self.device)
                env = {"state": state, "prev_state": ck.get("env_prev_state", state).to(self.device),
                       "prev_action": ck.get("env_prev_action", env["prev_action"]).to(self.device),
                       "gain": ck.get("env_gain", env["gain"]).to(self.device)}
                hist = ActorCriticHistory(**ck["history"])
                done_updates, transitions, self.floor = int(ck["updates"]), int(ck["transitions"]), float(ck["floor"])
                self._floor_sample = None
            t0 = time.perf_counter()
            moved0 = list(p._projected)
            targets: list[float] = []
            while done_updates < self.updates:
                # one model step of every episode
                obs = self._observe(env)
                if transitions < self.init_random_transitions:
                    u = torch.rand(self.num_envs, self._a_low.numel(), dtype=_DTYPE).to(self.device)
                    action = self._a_low + (self._a_high - self._a_low) * u
                else:
                    td = TensorDict({"observation": obs.float()}, batch_size=[self.num_envs])
                    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
                        action = self.loss.actor_network(td).get("action").to(_DTYPE)
                nxt, r01 = self._atoms(env["state"], action, gain=env["gain"])
                next_obs = self._next_observations(env["state"], action, nxt)
                step = TensorDict({"observation": obs.float(), "action": action.float(),
                                   "next": TensorDict({"observation": next_obs.float(), "reward": r01.float()},
                                                      batch_size=[self.num_envs])},
                                  batch_size=[self.num_envs])
                rb.extend(step.cpu() if off_cpu else step)
                transitions += self.num_envs
                env, t = self._advance(env, action, nxt[:, 0]), t + 1
                over = t >= int(p.horizon)
                if over.any():
                    env = self._restart(env, over, self._reset(self.num_envs, gen))
                    t = torch.where(over, torch.zeros_like(t), t)
                if transitions < min(self.init_random_transitions, self.buffer_size) or len(rb) < self.batch_size:
                    continue
                for _ in range(self.updates_per_round):
                    if p.target == "tv_s" and done_updates % self.floor_every == 0:
                        self._update_floor()
                    batch = rb.sample()
                    if off_cpu:
                        batch = batch.to(self.device)
                    out = self.loss(batch)
                    for opt in self.optimizers.values():
                        opt.zero_grad(set_to_none=True)
                    (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
                    for opt in self.optimizers.values():
                        opt.step()
                    self.target_updater.step()
                    done_updates += 1
                    if done_updates % self.log_every == 0 or done_updates == self.updates:
                        with torch.no_grad():
                            targets.append(float(self.loss._compute_target_v2(batch).mean()))
                        hist.mean_value.append(targets[-1])
                        hist.max_change.append(math.nan)
                        hist.floor.append(self.floor if p.target == "tv_s" else math.nan)
                        moved = (p._projected[0] - moved0[0], p._projected[1] - moved0[1])
                        hist.projected_fraction.append(moved[0] / moved[1] if moved[1] else 0.0)
                        hist.alpha.append(float(self.loss.log_alpha.detach().exp()))
                        with _fork_rng(self.device):
                            hist.model_return.append(self.model_return())
                        moved0 = list(p._projected)
                        if log is not None:
                            log(f"actor-critic {done_updates}/{self.updates}: target {targets[-1]:.3f}, "
                                f"alpha {hist.alpha[-1]:.4f}, return on f_hat {hist.model_return[-1]:.2f}")
                    if (path is not None and checkpoint_every > 0 and done_updates % checkpoint_every == 0
                            and done_updates < self.updates):
                        hist.seconds += time.perf_counter() - t0
                        t0 = time.perf_counter()
                        hist.updates = done_updates
                        n = len(rb)  # the filled part only (a clone: a saved view would carry the whole storage)
                        save_atomic(tensors_to({
                            "loss": dict(self.loss.state_dict()),
                            "optim": {k: o.state_dict() for k, o in self.optimizers.items()},
                            "buffer": rb.storage._storage[:n].clone().to_dict(), "buffer_len": n,
                            "cursor": int(rb.writer._cursor), "generator": gen.get_state(),
                            "torch_rng": torch.get_rng_state(), "env_state": env["state"], "env_t": t,
                            "env_prev_state": env["prev_state"], "env_prev_action": env["prev_action"],
                            "env_gain": env["gain"],
                            "history": asdict(hist), "updates": done_updates, "transitions": transitions,
                            "floor": self.floor,
                            **({"cuda_rng": torch.cuda.get_rng_state(self.device)} if on_cuda else {}),
                        }, "cpu"), path)
                    if done_updates >= self.updates:
                        break
            if p.target == "tv_s":
                self._update_floor()
        hist.updates = done_updates
        hist.seconds += time.perf_counter() - t0
        return hist
