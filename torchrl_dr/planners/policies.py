"""Policies of a fitted robust planner (:class:`~torchrl_dr.planners.fvi.RobustFittedValueIteration`).

Both are ``nn.Module`` s mapping observations [..., ds] to actions [..., da] inside the action box;
wrap them as ``TensorDictModule(policy, in_keys=["observation"], out_keys=["action"])`` (what
:func:`as_tensordict_policy` does). Both are deterministic: the random numbers they use are drawn
from a generator re-seeded with ``seed`` on every call (common random numbers: the same state
gives the same action).

* :class:`RobustGreedyPolicy`: pi(s) = argmax over the finite action set of the robust one-step
  lookahead Q(s, a) on the model. Suits small action sets (a grid of a 1-D or 2-D action box).
* :class:`ModelCEMPolicy`: the cross-entropy method over action sequences of length H on the
  model's nominal mean, scored by sum_t gamma^t r~_t + gamma^H V(s_H) with the robust V as terminal
  value; acts with the first action of the final mean. Suits long horizons the one-step lookahead
  cannot see through (Cartpole swing-up) and continuous multi-dimensional actions. With
  ``scenario_rho`` it is a robust (scenario) MPC: every sequence is rolled under each member of the
  ``"delta"`` model set (the predicted change rescaled per dimension by one of the 2 ds + 3
  vertices of [1 - rho, 1 + rho]^ds, held over the horizon) and scored by its worst member.

Device: both compute on the planner's ``device`` (observations are moved there) and return the
actions on the device of the observations they were given; their random draws come from CPU
generators (moved to the device), so every device uses the same numbers. For CPU envs and a
planner elsewhere, :func:`torchrl_dr.modules.on_device` moves the TensorDict entries once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_dr.modules.mpc import CEM_DEFAULTS
from torchrl_dr.planners.model_sets import delta_factors

__all__ = ["RobustGreedyPolicy", "ModelCEMPolicy", "as_tensordict_policy", "FittedPlanner"]

_DTYPE = torch.float64


class FittedPlanner(Protocol):
    """What the policies read of a fitted planner (:class:`~torchrl_dr.planners.fvi.RobustFittedValueIteration`
    is one): its action set, model, rewards in [0, 1], value V and robust Q."""

    device: torch.device
    actions: torch.Tensor
    num_samples: int
    noise_atoms: torch.Tensor | None
    gamma: float
    value: Callable[[torch.Tensor], torch.Tensor]
    dynamics: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

    def q_values(self, states: torch.Tensor, generator: torch.Generator | None = None,
                 noise: torch.Tensor | None = None, actions: torch.Tensor | None = None) -> torch.Tensor: ...

    def step_mean(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...

    def scaled_step(self, state: torch.Tensor, mean: torch.Tensor, factors: torch.Tensor) -> torch.Tensor: ...

    def reward01(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor: ...


class RobustGreedyPolicy(nn.Module):
    """pi(s) = argmax_{a in the action set} robust Q(s, a), with common random numbers per call.

    Args:
        planner: the fitted :class:`RobustFittedValueIteration`.
        num_samples: K for acting (default the planner's).
        seed: seed of the standardised draws (fixed once: same state, same action).
    """

    def __init__(self, planner: FittedPlanner, num_samples: int | None = None, seed: int = 0) -> None:
        super().__init__()
        self.planner = planner
        self._k = planner.num_samples if num_samples is None else int(num_samples)
        if self._k < 1:
            raise ValueError(f"num_samples must be >= 1, got {self._k}")
        self._gen_seed = int(seed)

    @torch.no_grad()
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Actions [..., da] for observations [..., ds] (in the observation's dtype and device)."""
        lead = observation.shape[:-1]
        p = self.planner
        s = observation.reshape(-1, observation.shape[-1]).to(p.device, _DTYPE)
        if p.noise_atoms is None:
            g = torch.Generator().manual_seed(self._gen_seed)
            z = torch.randn(1, p.actions.shape[0], self._k, s.shape[-1], generator=g, dtype=_DTYPE).to(p.device)
            z = z.expand(s.shape[0], *z.shape[1:])
        else:
            z = None
        q = p.q_values(s, noise=z)
        act = p.actions[q.argmax(-1)]
        return act.reshape(*lead, -1).to(observation.device, observation.dtype)


class ModelCEMPolicy(nn.Module):
    """CEM MPC on the planner's model with the robust value V as terminal value.

    For each state, ``num_candidates`` action sequences of length ``horizon`` are drawn from a
    diagonal Gaussian (initial mean: the box centre, std: half the box width), rolled on the
    nominal mean mu_n (next states projected onto S), scored by
    sum_{t<H} gamma^t r~(s_t, a_t, s_{t+1}) + gamma^H V(s_H) (rewards mapped to [0, 1], the units of
    V), and the Gaussian is refitted to the ``top_k`` best for ``iterations`` rounds. Candidates
    are drawn inside the action box (the Gaussian's samples are clamped to it, as TorchRL's
    ``CEMPlanner`` does); the returned action is the first action of the final mean.

    Args:
        planner: the fitted planner (model, reward, V, gamma).
        horizon: H, planning horizon (>= 1).
        num_candidates: action sequences per CEM round.
        top_k: elites per round (1 <= top_k <= num_candidates).
        iterations: CEM rounds.
        seed: seed of the candidate draws (re-seeded every call).
        min_std: floor of the sampling std, as a fraction of the half box width.
        scenario_rho: ``None`` (rollouts on the nominal mean), or the radius rho in (0, 1] of the
            scenario set: each sequence is rolled under every factor row d of
            :func:`~torchrl_dr.planners.model_sets.delta_factors` (s_{t+1} = proj_S(s_t + d * (mu_n(s_t, a_t) - s_t)),
            the same d at every step) and scored by the minimum over the 2 ds + 3 members. This is
            min over a finite model set of the return, the set of the ``"delta"`` target held fixed
            along the rollout; it costs 2 ds + 3 times the nominal rollouts.
    """

    def __init__(self, planner: FittedPlanner, horizon: int = CEM_DEFAULTS.horizon,
                 num_candidates: int = CEM_DEFAULTS.num_candidates, top_k: int = CEM_DEFAULTS.top_k,
                 iterations: int = CEM_DEFAULTS.iterations, seed: int = 0, min_std: float = 0.05,
                 scenario_rho: float | None = None) -> None:
        super().__init__()
        if scenario_rho is not None and not 0.0 < float(scenario_rho) <= 1.0:
            raise ValueError(f"scenario_rho must be None or lie in (0, 1], got {scenario_rho}")
        if horizon < 1 or num_candidates < 1 or iterations < 1 or not 1 <= top_k <= num_candidates:
            raise ValueError(
                "need horizon >= 1, num_candidates >= 1, iterations >= 1 and 1 <= top_k <= num_candidates, got "
                f"horizon={horizon}, num_candidates={num_candidates}, top_k={top_k}, iterations={iterations}"
            )
        if not 0.0 <= min_std < 1.0:
            raise ValueError(f"min_std must lie in [0, 1), got {min_std}")
        self.planner = planner
        self.horizon, self.num_candidates, self.top_k, self.iterations = (
            int(horizon), int(num_candidates), int(top_k), int(iterations))
        self._gen_seed = int(seed)
        acts = planner.actions
        self.register_buffer("low", acts.min(0).values)
        self.register_buffer("high", acts.max(0).values)
        self.min_std = float(min_std)
        self._discounts = planner.gamma ** torch.arange(self.horizon, dtype=_DTYPE, device=planner.device)
        self.scenario_rho = None if scenario_rho is None else float(scenario_rho)

    @torch.no_grad()
    def scores(self, states: torch.Tensor, sequences: torch.Tensor) -> torch.Tensor:
        """Scores [B, N] of action sequences [B, N, H, da] from states [B, ds]."""
        p = self.planner
        b, n = sequences.shape[:2]
        if states.device != p.device or sequences.device != p.device:  # forward moves observations, once
            raise ValueError(f"ModelCEMPolicy.scores computes on the planner's device {p.device}, got states on "
                             f"{states.device}, sequences on {sequences.device}; move them there")
        s = states.to(_DTYPE)[:, None, :].expand(b, n, -1)
        if self.scenario_rho is None:
            total = torch.zeros(b, n, dtype=_DTYPE, device=p.device)
            for t in range(self.horizon):
                s, r01 = p.step_mean(s, sequences[:, :, t])
                total += self._discounts[t] * r01
            return total + p.gamma**self.horizon * p.value(s)
        factors = delta_factors(s.shape[-1], self.scenario_rho).to(p.device)  # [D, ds]
        d = factors.shape[0]
        s = s[:, :, None, :].expand(b, n, d, -1)
        total = torch.zeros(b, n, d, dtype=_DTYPE, device=p.device)
        for t in range(self.horizon):
            a = sequences[:, :, None, t].expand(b, n, d, -1)
            nxt = p.scaled_step(s, p.dynamics(s, a).to(_DTYPE), factors)
            total += self._discounts[t] * p.reward01(s, a, nxt)
            s = nxt
        return (total + p.gamma**self.horizon * p.value(s)).min(-1).values

    @torch.no_grad()
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Actions [..., da] for observations [..., ds] (in the observation's dtype and device)."""
        lead = observation.shape[:-1]
        dev = self.low.device
        s = observation.reshape(-1, observation.shape[-1]).to(dev, _DTYPE)
        b, da = s.shape[0], self.low.numel()
        g = torch.Generator().manual_seed(self._gen_seed)
        half = (self.high - self.low) / 2
        mean = ((self.high + self.low) / 2).expand(b, self.horizon, da).clone()
        std = half.expand(b, self.horizon, da).clone()
        for _ in range(self.iterations):
            z = torch.randn(b, self.num_candidates, self.horizon, da, generator=g, dtype=_DTYPE).to(dev)
            seq = torch.maximum(torch.minimum(mean[:, None] + std[:, None] * z, self.high), self.low)
            score = self.scores(s, seq)
            elite = seq.gather(1, score.topk(self.top_k, dim=1).indices[:, :, None, None].expand(-1, -1, self.horizon, da))
            mean = elite.mean(1)
            std = torch.maximum(elite.std(1, unbiased=False), self.min_std * half)
        return mean[:, 0].reshape(*lead, da).to(observation.device, observation.dtype)


def as_tensordict_policy(policy: nn.Module) -> TensorDictModule:
    """Wraps an observation -> action module as a TorchRL policy (``observation`` -> ``action``).

    A module that declares ``in_keys`` (a policy with memory reads ``observation``,
    ``prev_observation`` and ``prev_action``) is called with those entries, in that order.
    """
    return TensorDictModule(policy, in_keys=list(getattr(policy, "in_keys", ["observation"])), out_keys=["action"])
