"""Robust fitted value iteration directly on a learned world model (no offline data).

Beyond the paper. Instead of generating 10^6 offline transitions on f_hat_n and running RFQI,
plan on the learned nominal model P_hat(s, a) = N(mu_n(s, a), Sigma) itself:

    for k = 1..iterations:
        draw states s_1..s_M (uniform over S, mixed with states the current policy visits on f_hat_n)
        for every action a_j of a finite set and every s_i:
            draw K next states s'_{ijk} = proj_S(mu_n(s_i, a_j) + Sigma^{1/2} z_k)
            Q(s_i, a_j) = robust target of the atoms y_k = r~(s_i, a_j, s'_k) + gamma V(s'_k)
        V <- fit(V, {(s_i, max_j Q(s_i, a_j))})

Robust targets (``target``), exact for the set they name over the K nominal atoms:

* ``"ksample"``: inf over {p : D(p || p_hat) <= rho} of E_p[y] on the K atoms
  (:func:`~torchrl_dr.objectives.worst_case_expectation`, divergence ``kl`` / ``chi2`` / ``tv``).
  With ``epistemic_beta`` = beta > 0 the atoms are drawn from N(mu_n, sigma^2 + beta^2 sigma_n^2(s, a)):
  an epistemic set that is wide where the GP is unsure (plain N(mu_n, sigma^2) atoms with
  sigma = 0.01 barely differ, so KL / chi2 sets on them are nearly inert).
* ``"tv_s"``: the paper's TV set over the whole state space S: mass rho may move anywhere in S,
  E[r~] + gamma inf_{TV(p, p_hat) <= rho} E_p[V(s')]. The infimum moves mass rho from the highest
  atoms onto m = min over S of V (the minimiser is one more atom, of nominal weight 0), so it is
  exact for the K-atom nominal; with a deterministic nominal (or identical atoms) it is the closed
  form (1 - rho) V(s') + rho m, i.e. R-contamination: the robust policy is the nominal one at
  discount gamma (1 - rho). m is the exact minimum of a grid value (its nodes), or the minimum of V
  on a fixed large uniform sample of S (``floor_states``, never a minibatch), re-evaluated every
  iteration. The reward is that of the nominal transition, as in RFQI.
* ``"action"``: the action-robust set (the probabilistic action-robust MDP of Tessler et al., 2019):
  with probability rho an adversary replaces the action by the worst one of the action set,
  Q(s, a) = (1 - rho) E[y(s, a)] + rho min_b E[y(s, b)]. The set {(1 - rho) P(.|s, a) + rho P(.|s, b)}
  lies inside the TV ball of radius rho, but the adversary may only move mass to states reachable
  from s in one step: on deterministic dynamics it is not R-contamination (the penalty depends on
  how much harm one bad action does from s), and it contains "a random action with probability
  rho" (the random-action perturbation). The min runs over the action set being scored (the
  planner's action grid unless ``q_values`` gets ``actions``).
* ``"delta"``: an adversarial model error: the adversary rescales the predicted state change
  mu_n(s, a) - s per dimension by a factor in [1 - rho, 1 + rho] (rho in (0, 1]), choosing the worst
  of the 2 ds + 3 vertices {1, 1 +- rho e_i, 1 +- rho 1} (:func:`delta_factors`):
  Q(s, a) = min_d r~(s, a, s'_d) + gamma V(s'_d), s'_d = proj_S(s + d * (mu_n(s, a) - s)). Exact for
  that finite set (an inner approximation of the box of factors). Scale-free: it perturbs the
  physics' effect sizes (a longer pendulum turns the same torque into a smaller change of speed),
  not the noise, which is what the K-sample sets on sigma = 0.01 atoms cannot reach. The atoms
  carry no transition noise.
* ``"gain"``: an actuator-gain set: the adversary scales the action's effect on the predicted
  next state, mu_n(s, a) - mu_n(s, a_0) with a_0 the centre of the action box (the zero action),
  by a gain c in [1 - rho, 1 + rho] (rho in (0, 1]), choosing the worst of the 3 points
  {1, 1 + rho, 1 - rho} (:func:`gain_factors`; one gain for all actuators):
  Q(s, a) = min_c r~(s, a, s'_c) + gamma V(s'_c), s'_c = proj_S(mu_n(s, a_0) + c (mu_n(s, a) - mu_n(s, a_0))).
  For control-affine dynamics s' = g(s) + B(s) a (Cartpole's force, Pendulum's torque, MuJoCo's
  joint torques over one control step, up to the integrator) this is exactly the model whose
  actuators are c times as strong, evaluated inside the data's action box. Exact for that finite
  set (the end points and the nominal, as ``"delta"``'s vertices). Unlike ``"delta"`` it leaves the
  passive dynamics mu_n(s, a_0) alone. The atoms carry no transition noise.
* ``"nominal"``: E[y] (non-robust fitted value iteration; the MVR+FVI control).

Rewards are computed on next states projected onto the state box (angles wrapped), as the
pipeline's learned env does, and mapped to [0, 1] with ``reward_bounds`` so values lie in
[0, 1 / (1 - gamma)] as the duals assume. The policies (:mod:`torchrl_dr.planners.policies`) are a
greedy robust one-step lookahead over the action set, or CEM over action sequences on the model
with the robust V as terminal value.

Device: a planner is built with its tensors on the CPU and moved with
:meth:`RobustFittedValueIteration.to` (``planner_from_gp`` moves it to the GP's device); its value
function, dynamics calls, rewards and targets then compute there. Its random draws (fit states,
next-state noise, floor sample) come from CPU generators and are moved to the device, so every
device draws the same numbers; its ``state_dict`` is device-free (CPU tensors).

Glossary (code name -> paper symbol):
    dynamics(s, a): mu_n(s, a), the learned nominal mean (state units).
    noise_std: Sigma^{1/2}, std of the nominal transition noise (state units), [ds].
    epistemic_std(s, a): sigma_n(s, a), the GP posterior std (state units).
    gamma: discount gamma.  rho: radius rho (float or callable (s, a) -> [...]).
    num_samples: K, next-state samples per (s, a).
    value: V, the robust value function; floor: m = min_S V.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch

from torchrl_dr.angles import wrap_angle
from torchrl_dr.checkpointing import load_tensors, save_atomic, tensors_to
from torchrl_dr.data.keys import wants_history
from torchrl_dr.objectives.functional import check_rho, worst_case_expectation
from torchrl_dr.planners.model_sets import ModelSetAtoms
from torchrl_dr.planners.policies import RobustGreedyPolicy
from torchrl_dr.planners.values import GridValueFunction, ValueFunction
from torchrl_dr.registry import DIVERGENCES

# the action grid, the state sampler and planner_from_gp: torchrl_dr.planners.gp_planner
__all__ = ["TARGETS", "RobustFittedValueIteration", "FitHistory"]

_DTYPE = torch.float64

#: robust targets of :class:`RobustFittedValueIteration`.
TARGETS = ("ksample", "tv_s", "action", "delta", "gain", "nominal")

Rho = float | Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class FitHistory:
    """Per-iteration diagnostics of :meth:`RobustFittedValueIteration.fit`.

    Attributes:
        mean_value: mean of the fitted targets max_j Q(s_i, a_j) per iteration.
        max_change: max |V_new(s) - V_old(s)| on that iteration's states.
        floor: the floor m = min_S V used by that iteration's targets (``tv_s`` only, else nan).
        projected_fraction: fraction of next-state atoms moved onto the state box.
        seconds: wall time of the fit (summed over resumed segments).
    """

    mean_value: list[float] = field(default_factory=list)
    max_change: list[float] = field(default_factory=list)
    floor: list[float] = field(default_factory=list)
    projected_fraction: list[float] = field(default_factory=list)
    seconds: float = 0.0


class RobustFittedValueIteration(ModelSetAtoms):
    """Robust fitted value iteration on a learned nominal model (see the module docstring).

    The tensors given are kept on the CPU (:attr:`device`); :meth:`to` moves the planner and its
    value function to another device, where ``dynamics``, ``epistemic_std``, ``reward_fn`` and
    ``rho`` are then called with tensors of that device (the samplers keep drawing on the CPU).

    Args:
        dynamics: (state [..., ds], action [..., da]) -> mu(s, a) [..., ds], the nominal mean.
        noise_std: std of the nominal Gaussian noise per state dim (state units), scalar or [ds].
        reward_fn: (state, action, next_state) -> reward [...] in simulator units.
        reward_bounds: (r_min, r_max), used to map rewards to [0, 1].
        state_sampler: (n, generator) -> states [n, ds] spread over S (uniform part of the fit
            states, and the floor sample).
        actions: the finite action set [J, da] (e.g. :func:`~torchrl_dr.planners.gp_planner.action_grid`).
        value_fn: the value function V (:class:`~torchrl_dr.planners.values.GridValueFunction`, :class:`~torchrl_dr.planners.values.MLPValueFunction`).
        gamma: discount gamma in (0, 1).
        divergence: ``"kl"``, ``"chi2"`` or ``"tv"`` (``target="ksample"``).
        rho: radius, a float or a callable (state [M, J, ds], action [M, J, da]) -> [M, J].
        target: ``"ksample"``, ``"tv_s"``, ``"action"``, ``"delta"``, ``"gain"`` or ``"nominal"`` (see
            the module docstring).
        num_samples: K next-state samples per (s, a) (ignored when ``noise_atoms`` is given).
        angle_dims: state indices wrapped to [-pi, pi) after adding noise.
        state_bounds: (low, high) of S; when given, next states are projected onto it (non-angle
            dims) before reward and value, and the moved fraction is logged.
        noise_atoms: optional fixed standardised atoms z [K, ds] (e.g. quadrature nodes) instead
            of fresh Gaussian draws; ``atom_weights`` [K] are then the nominal weights.
        atom_weights: nominal probabilities of ``noise_atoms`` (default uniform).
        epistemic_std: optional (state, action, return_mean=False) -> sigma_n(s, a) [..., ds]
            (state units), or (mu_n, sigma_n) with ``return_mean=True`` (one model call for both);
            with ``epistemic_beta`` > 0 the atoms' variance is noise_std^2 + beta^2 sigma_n^2.
        epistemic_beta: beta of the epistemic widening (0 = off).
        floor_states: number of uniform states of S on which m = min_S V is estimated
            (``tv_s``); drawn once (fixed) from ``state_sampler`` with ``floor_seed``.
        floor_seed: seed of the floor sample.
        initial_state_sampler: (n, generator) -> s_0 [n, ds]; needed for ``policy_state_fraction``.
        horizon: rollout length on the model for the visited-state part.
        policy_state_fraction: fraction of each iteration's states drawn from states the current
            greedy policy visits on the model (0 = uniform over S only).
        policy_refresh_every: iterations between re-rolling the visited states.
        policy_rollouts: episodes rolled on the model per refresh.
        chunk: states per batch in :meth:`q_values`.
    """

    def __init__(
        self,
        dynamics: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        noise_std: torch.Tensor | float,
        reward_fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor],
        reward_bounds: tuple[float, float],
        state_sampler: Callable[[int, torch.Generator], torch.Tensor],
        actions: torch.Tensor,
        value_fn: ValueFunction,
        gamma: float = 0.99,
        divergence: Literal["kl", "chi2", "tv"] = "kl",
        rho: Rho = 0.1,
        target: Literal["ksample", "tv_s", "nominal"] = "ksample",
        num_samples: int = 16,
        angle_dims: Sequence[int] = (),
        state_bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
        noise_atoms: torch.Tensor | None = None,
        atom_weights: torch.Tensor | None = None,
        epistemic_std: Callable[..., Any] | None = None,
        epistemic_beta: float = 0.0,
        floor_states: int = 4096,
        floor_seed: int = 0,
        initial_state_sampler: Callable[[int, torch.Generator], torch.Tensor] | None = None,
        horizon: int | None = None,
        policy_state_fraction: float = 0.0,
        policy_refresh_every: int = 10,
        policy_rollouts: int = 64,
        chunk: int = 1024,
    ) -> None:
        if not 0.0 < gamma < 1.0:
            raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
        r_min, r_max = float(reward_bounds[0]), float(reward_bounds[1])
        if not (math.isfinite(r_min) and math.isfinite(r_max) and r_max > r_min):
            raise ValueError(f"reward_bounds must be finite with r_max > r_min, got {reward_bounds}")
        if actions.ndim != 2 or actions.shape[0] < 1:
            raise ValueError(f"actions must have shape [J, da], got {tuple(actions.shape)}")
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        if divergence not in DIVERGENCES:
            raise ValueError(f"divergence must be one of {DIVERGENCES}, got {divergence!r}")
        if target != "nominal" and not callable(rho):
            # tv_s moves a mass rho, action mixes with probability rho, delta / gain scale by 1 +- rho: (0, 1]
            rho = float(check_rho(rho, "tv" if target in ("tv_s", "action", "delta", "gain") else divergence))
        if noise_atoms is None and num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}")
        if not (math.isfinite(epistemic_beta) and epistemic_beta >= 0):
            raise ValueError(f"epistemic_beta must be finite and >= 0, got {epistemic_beta}")
        if epistemic_beta > 0 and epistemic_std is None:
            raise ValueError("epistemic_beta > 0 needs epistemic_std (the model's posterior std)")
        if epistemic_beta > 0 and target != "ksample":
            raise ValueError(f"epistemic_beta > 0 widens the K-sample set only; got target={target!r} "
                             "(the nominal and TV-over-S targets use the nominal transition)")
        if not 0.0 <= policy_state_fraction <= 1.0:
            raise ValueError(f"policy_state_fraction must lie in [0, 1], got {policy_state_fraction}")
        if policy_state_fraction > 0 and (initial_state_sampler is None or horizon is None or horizon < 1):
            raise ValueError("policy_state_fraction > 0 needs initial_state_sampler and horizon >= 1")
        if policy_refresh_every < 1 or policy_rollouts < 1 or floor_states < 1 or chunk < 1:
            raise ValueError(
                "policy_refresh_every, policy_rollouts, floor_states and chunk must be >= 1, got "
                f"{policy_refresh_every}, {policy_rollouts}, {floor_states}, {chunk}"
            )
        self.dynamics = dynamics
        self.noise_std = torch.as_tensor(noise_std, dtype=_DTYPE)
        if not torch.isfinite(self.noise_std).all() or (self.noise_std < 0).any():
            raise ValueError(f"noise_std must be finite and >= 0, got {self.noise_std.tolist()}")
        self.reward_fn = reward_fn
        self.r_min, self.r_span = r_min, r_max - r_min
        self.state_sampler = state_sampler
        self.actions = actions.to(_DTYPE)
        #: a_0, the centre of the action box (the zero action): the ``"gain"`` target's passive action
        self.passive_action = (self.actions.min(0).values + self.actions.max(0).values) / 2
        self.value = value_fn
        self.gamma = float(gamma)
        self.divergence = divergence
        self.rho = rho
        self.target = target
        self.num_samples = int(num_samples)
        self.angle_dims = tuple(int(i) for i in angle_dims)
        if state_bounds is not None:
            low, high = (torch.as_tensor(b, dtype=_DTYPE).reshape(-1) for b in state_bounds)
            free = torch.ones_like(low, dtype=torch.bool)
            free[list(self.angle_dims)] = False
            self._box = (low, high, free)
        else:
            self._box = None
        self.noise_atoms = None if noise_atoms is None else noise_atoms.to(_DTYPE)
        self.atom_weights = None if atom_weights is None else atom_weights.to(_DTYPE)
        self.epistemic_std = epistemic_std
        self.epistemic_beta = float(epistemic_beta)
        self.floor_states = int(floor_states)
        self.floor_seed = int(floor_seed)
        self.initial_state_sampler = initial_state_sampler
        self.horizon = None if horizon is None else int(horizon)
        self.policy_state_fraction = float(policy_state_fraction)
        self.policy_refresh_every = int(policy_refresh_every)
        self.policy_rollouts = int(policy_rollouts)
        self.chunk = int(chunk)
        self.floor = 0.0
        #: the robust actor-critic trained on this planner's model (``route=actor_critic``), else None
        self.actor_critic: Any = None
        self._floor_sample: torch.Tensor | None = None
        self._visited: torch.Tensor | None = None
        self._projected = [0, 0]
        #: where the planner's tensors live and its backups run (:meth:`to`)
        self.device = torch.device("cpu")
        self.to(self.device)

    def to(self, device: str | torch.device) -> RobustFittedValueIteration:
        """Moves every tensor the planner holds, and its value function, to ``device``; returns self.

        The callables it was given (``dynamics``, ``reward_fn``, ``epistemic_std``, a callable
        ``rho``) must accept tensors of ``device`` (e.g. a GP moved there); the samplers may draw
        on the CPU (their draws are moved). Build an actor-critic on the planner after moving it.

        Args:
            device: the target device.

        Returns:
            self.
        """
        dev = torch.device(device)
        for name, value in list(vars(self).items()):
            if isinstance(value, torch.Tensor):
                setattr(self, name, value.to(dev))
            elif isinstance(value, tuple) and value and all(isinstance(v, torch.Tensor) for v in value):
                setattr(self, name, tuple(v.to(dev) for v in value))
        if callable(getattr(self.value, "to", None)):
            self.value = self.value.to(dev)
        self.device = dev
        return self

    # ------------------------------------------------------------------ model step
    def project(self, states: torch.Tensor) -> torch.Tensor:
        """Wraps angle dims to [-pi, pi) and projects the others onto the state box (if given)."""
        out = states
        if self.angle_dims:
            out = out.clone()
            idx = list(self.angle_dims)
            out[..., idx] = wrap_angle(out[..., idx])
        if self._box is not None:
            low, high, free = self._box
            clamped = torch.where(free, out.clamp(low, high), out)
            moved = (clamped != out).any(-1)
            self._projected[0] += int(moved.sum())
            self._projected[1] += moved.numel()
            out = clamped
        return out

    def radius(self, state: torch.Tensor, action: torch.Tensor) -> float | torch.Tensor:
        """rho at (s, a): the fixed radius, or the callable's per-pair radii [...] (float64)."""
        return self.rho(state, action).to(_DTYPE) if callable(self.rho) else self.rho

    def reward01(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """The known reward mapped to [0, 1] by ``reward_bounds``."""
        return (self.reward_fn(state, action, next_state).to(_DTYPE) - self.r_min) / self.r_span

    def step_mean(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One nominal-mean model step: (projected mu_n(s, a), r~(s, a, s')) for [..., ds] / [..., da]."""
        nxt = self.project(self.dynamics(state, action).to(_DTYPE))
        return nxt, self.reward01(state, action, nxt)

    # ------------------------------------------------------------------ backup
    def _noise(self, m: int, j: int, ds: int, generator: torch.Generator | None) -> torch.Tensor:
        if self.noise_atoms is not None:
            return self.noise_atoms.expand(m, j, *self.noise_atoms.shape)
        return torch.randn(m, j, self.num_samples, ds, generator=generator, dtype=_DTYPE).to(self.device)

    def update_floor(self) -> float:
        """Re-estimates m = min_S V (``tv_s``): exact for a grid value, else on the fixed floor sample."""
        if isinstance(self.value, GridValueFunction):
            self.floor = float(self.value.values.min())  # a multilinear interpolant is extreme at nodes
            return self.floor
        if self._floor_sample is None:
            gen = torch.Generator().manual_seed(self.floor_seed)
            self._floor_sample = self.state_sampler(self.floor_states, gen).to(self.device, _DTYPE)
        self.floor = float(self.value(self._floor_sample).min())
        return self.floor

    @torch.no_grad()
    def q_values(self, states: torch.Tensor, generator: torch.Generator | None = None,
                 noise: torch.Tensor | None = None, actions: torch.Tensor | None = None) -> torch.Tensor:
        """Robust Q(s_i, a_j) for states [M, ds] and every action of the set, [M, J].

        Args:
            states: [M, ds].
            generator: for the K next-state draws.
            noise: optional standardised draws z [M, J, K, ds] (common random numbers).
            actions: optional action set [J, da] (default the planner's).

        Returns:
            The robust target per (s, a), float64, in [0, 1 / (1 - gamma)] units.

        Raises:
            ValueError: ``states`` not [M, ds] or with NaN/inf, or ``noise`` of the wrong shape.
        """
        if not isinstance(states, torch.Tensor) or states.ndim != 2:
            raise ValueError(f"states must be a tensor [M, ds], got {getattr(states, 'shape', type(states).__name__)}")
        if not torch.isfinite(states).all():
            raise ValueError("states contain NaN or inf; expected finite states")
        wrong = [f"{name} on {t.device}" for name, t in (("states", states), ("actions", actions), ("noise", noise))
                 if t is not None and t.device != self.device]
        if wrong:  # no silent copy: the policies move their observations here once, on purpose
            raise ValueError(f"q_values computes on the planner's device {self.device}, got {', '.join(wrong)}; "
                             "move them there (or call a policy, which does)")
        acts = self.actions if actions is None else actions.to(_DTYPE)
        states = states.to(_DTYPE)
        m, ds = states.shape
        j = acts.shape[0]
        if noise is not None and (noise.ndim != 4 or noise.shape[:2] != (m, j) or noise.shape[-1] != ds):
            raise ValueError(f"noise must have shape [M={m}, J={j}, K, ds={ds}], got {tuple(noise.shape)}")
        out = []
        for start in range(0, m, self.chunk):
            s = states[start : start + self.chunk]
            b = s.shape[0]
            s_rep = s[:, None, :].expand(b, j, ds)
            a_rep = acts[None].expand(b, j, -1)
            std = self.noise_std.expand(ds)
            if self.epistemic_beta > 0:  # ksample only (checked in __init__)
                mean, sig_n = self.epistemic_std(s_rep, a_rep, return_mean=True)
                mean, sig_n = mean.to(_DTYPE), sig_n.to(_DTYPE)
                std = torch.sqrt(std**2 + self.epistemic_beta**2 * sig_n**2)[:, :, None, :]  # [b, J, 1, ds]
            else:
                mean = self.dynamics(s_rep, a_rep).to(_DTYPE)  # [b, J, ds]
            rho = self.radius(s_rep, a_rep) if self.target != "nominal" else None
            if self.target in ("delta", "gain"):  # the worst rescaling of the predicted change (no noise atoms)
                # [b, J, 2 ds + 3, ds] (delta) or [b, J, 3, ds] (gain)
                if self.target == "delta":
                    nxt = self.delta_atoms(s_rep, mean, rho)
                else:  # mu_n(s, a_0) once per state, broadcast over the action set
                    passive = self.dynamics(s, self.passive_action.expand(b, -1))[:, None, :]
                    nxt = self.gain_atoms(s_rep, mean, rho, passive=passive)
                k = nxt.shape[2]
                r01 = self.reward01(s_rep[:, :, None].expand(b, j, k, ds), a_rep[:, :, None].expand(b, j, k, -1), nxt)
                out.append((r01 + self.gamma * self.value(nxt)).min(-1).values)
                continue
            z = self._noise(b, j, ds, generator) if noise is None else noise[start : start + b]
            z = z.to(_DTYPE)
            nxt = self.project(mean[:, :, None, :] + std * z)  # [b, J, K, ds]
            k = nxt.shape[2]
            r01 = self.reward01(s_rep[:, :, None].expand(b, j, k, ds), a_rep[:, :, None].expand(b, j, k, -1), nxt)
            v = self.value(nxt)
            if self.target == "ksample":
                out.append(worst_case_expectation(r01 + self.gamma * v, rho, self.divergence, weights=self.atom_weights))
                continue
            w = self.atom_weights if self.atom_weights is not None else torch.full((k,), 1.0 / k, dtype=_DTYPE, device=self.device)
            mean_r, mean_v = (r01 * w).sum(-1), (v * w).sum(-1)
            if self.target == "nominal":
                out.append(mean_r + self.gamma * mean_v)
            elif self.target == "action":  # with probability rho the adversary takes the worst action of the set
                y = mean_r + self.gamma * mean_v  # [b, J]
                out.append((1.0 - rho) * y + rho * y.min(-1, keepdim=True).values)
            else:  # tv_s: the TV ball over S on the continuation, reward of the nominal transition
                floor = torch.full((*v.shape[:-1], 1), self.floor, dtype=_DTYPE, device=self.device)
                w_s = torch.cat([w, torch.zeros(1, dtype=_DTYPE, device=self.device)])  # the minimiser of V over S: weight 0 under p_hat
                out.append(mean_r + self.gamma * worst_case_expectation(torch.cat([v, floor], -1), rho, "tv", weights=w_s))
        return torch.cat(out)

    # ------------------------------------------------------------------ states
    @torch.no_grad()
    def rollout(self, policy: Callable[[torch.Tensor], torch.Tensor], initial: torch.Tensor,
                horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Rolls ``policy`` (states -> actions) on the nominal mean model.

        Args:
            policy: maps states [B, ds] to actions [B, da] (given states on :attr:`device`); a policy
                with memory (its ``in_keys`` name ``prev_observation`` / ``prev_action``, e.g. the
                actor-critic's with ``history``) maps
                (s_t, s_(t-1), a_(t-1)) to actions, with s_(-1) = s_0 and a_(-1) = a_0.
            initial: s_0 [B, ds] (any device: moved to the planner's).
            horizon: steps.

        Returns:
            ``(visited [horizon, B, ds], returns [B])``: the states the policy acted in and the
            undiscounted return in simulator reward units (on :attr:`device`).
        """
        s = initial.to(self.device, _DTYPE)
        visited, ret = [], torch.zeros(s.shape[0], dtype=_DTYPE, device=self.device)
        memory = wants_history(policy)
        prev_s, prev_a = s, self.passive_action.to(self.device, _DTYPE).expand(s.shape[0], -1)
        for _ in range(horizon):
            visited.append(s)
            a = (policy(s, prev_s, prev_a) if memory else policy(s)).to(self.device, _DTYPE)
            nxt, r01 = self.step_mean(s, a)
            ret += r01 * self.r_span + self.r_min
            prev_s, prev_a, s = s, a, nxt
        return torch.stack(visited), ret

    def _fit_states(self, n: int, generator: torch.Generator, iteration: int) -> torch.Tensor:
        n_pol = int(round(self.policy_state_fraction * n))
        uniform = self.state_sampler(n - n_pol, generator).to(self.device, _DTYPE) if n_pol < n else None
        if n_pol == 0:
            return uniform
        if self._visited is None or iteration % self.policy_refresh_every == 0:
        
            greedy = RobustGreedyPolicy(self, seed=int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
            init = self.initial_state_sampler(self.policy_rollouts, generator).to(self.device, _DTYPE)
            self._visited = self.rollout(greedy, init, self.horizon)[0].reshape(-1, init.shape[-1])
        idx = torch.randint(0, self._visited.shape[0], (n_pol,), generator=generator)
        visited = self._visited[idx.to(self.device)]
        return visited if uniform is None else torch.cat([uniform, visited])

    # ------------------------------------------------------------------ fitting
    def state_dict(self) -> dict[str, Any]:
        """The planner's learned state (tensors and plain containers only, on the CPU: device-free)."""
        return tensors_to({"value": self.value.state_dict(), "floor": self.floor,
                           "visited": self._visited, "projected": list(self._projected)}, "cpu")

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict` (saved on any device) onto the planner's :attr:`device`."""
        self.value.load_state_dict(state["value"])
        self.floor = float(state["floor"])
        self._visited = None if state["visited"] is None else state["visited"].to(self.device)
        self._projected = [int(x) for x in state["projected"]]

    def fit(self, iterations: int, states_per_iteration: int, generator: torch.Generator,
            callback: Callable[[int, RobustFittedValueIteration], None] | None = None,
            checkpoint_path: Path | str | None = None, checkpoint_every: int = 0) -> FitHistory:
        """Runs robust fitted value iteration (resumable).

        Args:
            iterations: number of backups.
            states_per_iteration: M states per backup.
            generator: seeds the states and next-state draws.
            callback: optional (iteration, self) hook.
            checkpoint_path: file for resumable checkpoints (loaded first when it exists: the
                fit continues bit-identically from the saved iteration).
            checkpoint_every: iterations between checkpoints (0 = never write one).

        Returns:
            A :class:`FitHistory`.
        """
        if iterations < 1 or states_per_iteration < 1:
            raise ValueError(f"iterations and states_per_iteration must be >= 1, got {iterations}, {states_per_iteration}")
        hist, start = FitHistory(), 0
        path = Path(checkpoint_path) if checkpoint_path is not None else None
        if path is not None and path.exists():
            ck = load_tensors(path, what="planner checkpoint")
            self.load_state_dict(ck["planner"])
            generator.set_state(ck["generator"])
            hist = FitHistory(**ck["history"])
            start = int(ck["iteration"])
        t0 = time.perf_counter()
        for it in range(start, iterations):
            states = self._fit_states(states_per_iteration, generator, it)
            floor = self.update_floor() if self.target == "tv_s" else math.nan
            before = list(self._projected)
            targets = self.q_values(states, generator).max(-1).values
            old = self.value(states)
            self.value.fit(states, targets)
            hist.mean_value.append(float(targets.mean()))
            hist.max_change.append(float((self.value(states) - old).abs().max()))
            hist.floor.append(floor)
            moved, total = self._projected[0] - before[0], self._projected[1] - before[1]
            hist.projected_fraction.append(moved / total if total else 0.0)
            if callback is not None:
                callback(it, self)
            if path is not None and checkpoint_every > 0 and (it + 1) % checkpoint_every == 0 and it + 1 < iterations:
                hist.seconds += time.perf_counter() - t0
                t0 = time.perf_counter()
                save_atomic({"planner": self.state_dict(), "generator": generator.get_state(),
                             "history": asdict(hist), "iteration": it + 1}, path)
        if self.target == "tv_s":
            self.update_floor()
        hist.seconds += time.perf_counter() - t0
        return hist

    def policy(self, num_samples: int | None = None, seed: int = 0) -> RobustGreedyPolicy:
        """The greedy one-step robust lookahead policy pi(s) = argmax_a Q(s, a) on the model."""
    
        return RobustGreedyPolicy(self, num_samples=num_samples, seed=seed)


