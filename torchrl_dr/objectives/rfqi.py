"""Robust Fitted Q-Iteration (Panaganti et al. 2022) as a TorchRL LossModule, for TV / KL / chi2.

The robust target of a transition (s, a) is inf_{p in P(s, a)} E_p[r~ + gamma (1 - term) V(s')],
P(s, a) = {p : D(p || p_hat(s, a)) <= rho}, rewards mapped to [0, 1] first (values in
[0, 1/(1 - gamma)]). Two ways to form it:

* ``sample_mode="k_samples"``: the transition carries K next states drawn from the nominal model
  (the learned GP env), and the target is :func:`worst_case_expectation` over the K backups
  y_k = r~_k + gamma (1 - term_k) V(s'_k), exactly, for ``tv``, ``kl`` and ``chi2``.
* ``sample_mode="single"``: one s' per (s, a) (a dataset of single transitions). Only ``tv`` is
  supported. The TV robust value of (s, a) is the dual
  sup_eta {eta - E_{s'}[(eta - y)_+] - rho (eta - m)_+}, where m is the lowest value the adversary
  can move mass to (TV sets are not restricted to the nominal support, so m = inf y over S).
  ``tv_target`` picks the per-sample target:

  - ``"closed_form"``: y - rho (y - m)_+ = (1 - rho) y + rho min(y, m), the dual at its maximiser
    eta* = y when the data are deterministic (one next state per (s, a): the learned model's mean
    f_hat_n, or a noise-free simulator). There it is the exact TV robust backup (R-contamination:
    the nominal backup at discount gamma (1 - rho), plus rho m). On stochastic data its expectation
    (1 - rho) E[y] + rho m is an upper bound of the robust value (mass rho is taken from the mean,
    not from the highest next states). No dual network.
  - ``"dual_clamped"``: the dual at the network's eta(s, a),
    eta - (eta - y)_+ - rho (eta - m)_+, clamped below at min(y, m): a target that is never below
    the floor m (for y >= m) for any eta. It equals the closed form at eta = eta*(deterministic
    data); on stochastic data its expectation lies between the dual lower bound at eta(s, a) and
    the closed form (the clamp only lifts samples whose dual term fell below m).
  - ``"dual"``: the unclamped dual at eta(s, a), the released RFQI's target (kept for comparison).
    Its expectation over s' is a lower bound of the robust value, tight only at eta*; an eta far
    above every y gives y - rho (eta - m), unboundedly below m (reference notes section 4).

  The dual network eta(s, a) of the two dual targets is trained per sample by ``loss_dual``, the
  negated unclamped dual (a pinball loss whose minimiser is the (1 - rho)-quantile of y given
  (s, a)), one gradient step per update.

  ``tv_floor`` picks the estimate of m:

  - ``"state_sample"``: m = gamma * q_alpha({V(s_j)}), a low quantile ``floor_quantile`` (0 = the
    minimum) of the target V over a fixed uniform sample s_1..s_n of the state box S
    (``floor_states`` states, drawn once from the loss's seed; decoder latents fixed with them),
    refreshed every ``floor_every`` calls of ``forward`` (one per update of the trainer). With
    rewards mapped to [0, 1] (r~ >= 0) this bounds inf_{s'} y = inf_{s'} r~ + gamma V(s') from
    below, and it does not depend on the minibatch. With ``floor_clip`` (the default) the quantile
    is projected onto the value range [0, 1 / (1 - gamma)] of every valid V before the factor
    gamma: a uniform sample of a box of several dimensions lies mostly off the data, where the
    network extrapolates, and an unclipped minimum there can sit below 0 and drag every target
    with it (on Cartpole the critics of RFQI and MVR+RFQI ran down to Q = -92 and -64 in 5000
    updates, against a valid range of [0, 100]). The logged ``tv_floor_value`` is the m used.
  - ``"batch"``: the minimum of y over the minibatch (biased, noisy, and it changes with the batch
    size; kept for comparison).
  - ``"zero"``: m = 0, the lower end of the value range (the released RFQI's convention; the most
    conservative).

  ``kl`` / ``chi2`` are *not* supported in this mode: their duals put a log / square root around
  the expectation over s', so one next state per (s, a) gives no unbiased per-sample target;
  asking for them raises ``ValueError`` (use K-sample data from the model instead).

Departures from the released RFQI (reference notes section 4): eta is a function of (s, a) trained
per sample (no batch broadcast), it takes one gradient step per update with the other networks
(no inner loop of 10^4 Adam steps), the target is masked on ``terminated``, and rewards are mapped
to [0, 1] before the dual.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from torchrl_dr.modules.bcq import DualNetwork
from torchrl_dr.objectives.construction import as_network
from torchrl_dr.objectives.construction import clip_to_value_range
from torchrl_dr.objectives.fqi import FQILoss, SampleMode
from torchrl_dr.objectives.functional import check_rho, worst_case_expectation

__all__ = ["RFQILoss", "tv_sample_target", "TV_TARGETS", "TV_FLOORS"]

#: per-sample TV targets of single-sample mode (see the module docstring).
TV_TARGETS = ("closed_form", "dual_clamped", "dual")
#: estimates of the TV floor m (see the module docstring).
TV_FLOORS = ("state_sample", "batch", "zero")


def tv_sample_target(
    y: Tensor, floor: Tensor, rho: float | Tensor, mode: str, eta: Tensor | None = None
) -> Tensor:
    """Single-sample TV target of backups ``y`` (see the module docstring for what each estimates).

    Args:
        y: one-step backups r~ + gamma (1 - term) V(s'), [B].
        floor: m, the lowest value the adversary can move mass to (scalar or [B]).
        rho: TV radius (float or [B]).
        mode: ``"closed_form"`` (y - rho (y - m)_+), ``"dual_clamped"`` (the dual at ``eta``, at
            least min(y, m)) or ``"dual"`` (the dual at ``eta``).
        eta: the dual variable eta(s, a), [B] (the two dual modes).

    Returns:
        The per-sample targets, [B].

    Raises:
        ValueError: an unknown ``mode``, or a dual mode without ``eta``.
    """
    if mode not in TV_TARGETS:
        raise ValueError(f"tv_target must be one of {TV_TARGETS}, got {mode!r}")
    if mode == "closed_form":
        return y - rho * (y - floor).clamp_min(0.0)
    if eta is None:
        raise ValueError(f"tv_target={mode!r} needs the dual variable eta")
    dual = eta - (eta - y).clamp_min(0.0) - rho * (eta - floor).clamp_min(0.0)
    if mode == "dual":
        return dual
    return torch.maximum(dual, torch.minimum(y, floor.expand_as(y) if isinstance(floor, Tensor) else floor))


class RFQILoss(FQILoss):
    """RFQI loss: FQI with the robust target (see the module docstring for the two modes).

    Args:
        observation_dim: d_s (or None: from ``observation_spec``).
        action_dim: d_a (or None: from ``action_spec``).

    Keyword Args:
        divergence: ``"tv"``, ``"kl"`` or ``"chi2"`` (conventions of
            :func:`~torchrl_dr.objectives.worst_case_expectation`).
        rho: uncertainty-set radius rho (tv: (0, 1]; kl, chi2: > 0).
        reward_bounds: (r_min, r_max), required: the duals assume rewards in [0, 1].
        sample_mode: ``"k_samples"`` (any divergence) or ``"single"`` (``tv`` only).
        dual_network: replacement for the default :class:`DualNetwork` eta(s, a) (64-64), called as
            ``dual_network(features, action) -> [B]`` in value units (single-sample mode with a dual
            target only); or a TensorDict module reading (features, action) at its two in keys
            (a [B, 1] output is read as [B]).
        tv_target: ``"closed_form"``, ``"dual_clamped"`` (default) or ``"dual"`` (the released
            RFQI's): the per-sample TV target of single-sample mode (see the module docstring).
        tv_floor: ``"state_sample"``, ``"batch"`` (default, kept for comparison) or ``"zero"``: the
            estimate of the value m the TV adversary moves mass to in single-sample mode.
            ``"state_sample"`` needs ``observation_bounds`` (the state box S).
        floor_quantile: alpha in [0, 1) of ``tv_floor="state_sample"`` (0: the minimum).
        floor_states: n, the size of its fixed uniform state sample (>= 1).
        floor_every: updates between its refreshes (>= 1).
        floor_clip: project the state-sample quantile onto the value range [0, 1 / (1 - gamma)]
            (default); False keeps the raw quantile (the behaviour before the option existed).
        per_sample_rho: read a radius rho(s, a) per transition from the batch (key ``rho``, e.g.
            :class:`torchrl_dr.theory.radius.CalibratedRadius`) instead of the constant ``rho``;
            values outside the divergence's range raise ``ValueError``.
        **kwargs: everything :class:`FQILoss` takes (action_bounds, gamma, networks, ...).

    ``forward`` additionally returns ``loss_dual`` and ``dual_value`` (mean eta) in single-sample
    mode with a dual target, ``tv_floor_value`` (m) in single-sample mode, and
    ``nominal_target_value`` (the non-robust target's mean) in both.
    """

    @dataclass
    class _AcceptedKeys(FQILoss._AcceptedKeys):
        """FQILoss's keys plus ``rho``: the per-sample radius rho(s, a) [B] or [B, 1], read only
        when the loss is built with ``per_sample_rho=True``."""

        rho: NestedKey = "rho"

    default_keys = _AcceptedKeys
    out_keys = FQILoss.out_keys + ["nominal_target_value", "loss_dual", "dual_value", "tv_floor_value"]

    def __init__(
        self,
        observation_dim: int | None = None,
        action_dim: int | None = None,
        *,
        divergence: Literal["tv", "kl", "chi2"] = "tv",
        rho: float = 0.5,
        reward_bounds: tuple[float, float] | None = None,
        sample_mode: SampleMode = "k_samples",
        dual_network: nn.Module | None = None,
        tv_target: Literal["closed_form", "dual_clamped", "dual"] = "dual_clamped",
        tv_floor: Literal["state_sample", "batch", "zero"] = "batch",
        floor_quantile: float = 0.0,
        floor_states: int = 1024,
        floor_every: int = 100,
        floor_clip: bool = True,
        per_sample_rho: bool = False,
        **kwargs,
    ) -> None:
        rho = float(check_rho(rho, divergence))
        if reward_bounds is None:
            raise ValueError(
                "RFQILoss needs reward_bounds=(r_min, r_max) (e.g. sim.reward_bounds): the robust duals "
                "assume rewards mapped to [0, 1]"
            )
        if sample_mode == "single" and divergence != "tv":
            raise ValueError(
                f"single-sample RFQI supports divergence='tv' only, got {divergence!r}: the {divergence} "
                "dual is not an expectation over s' of a per-sample term; use sample_mode='k_samples' "
                "with K next-state samples from the nominal model"
            )
        if tv_target not in TV_TARGETS:
            raise ValueError(f"tv_target must be one of {TV_TARGETS}, got {tv_target!r}")
        if tv_floor not in TV_FLOORS:
            raise ValueError(f"tv_floor must be one of {TV_FLOORS}, got {tv_floor!r}")
        if not 0.0 <= float(floor_quantile) < 1.0:
            raise ValueError(f"floor_quantile must lie in [0, 1), got {floor_quantile}")
        if int(floor_states) < 1 or int(floor_every) < 1:
            raise ValueError(f"floor_states and floor_every must be >= 1, got {floor_states} and {floor_every}")
        if int(kwargs.get("model_horizon", 1)) != 1:
            raise ValueError(f"model_horizon={kwargs['model_horizon']} is FQI's (non-robust) H-step backup; the robust "
                             "targets are one-step operators, expected model_horizon=1")
        super().__init__(observation_dim, action_dim, reward_bounds=reward_bounds, sample_mode=sample_mode, **kwargs)
        if tv_floor == "state_sample" and self.observation_box is None:
            raise ValueError("tv_floor='state_sample' needs observation_bounds or a bounded observation_spec "
                             "(the state box S to sample)")
        self.divergence, self.rho, self.tv_target, self.tv_floor = divergence, rho, tv_target, tv_floor
        self.floor_quantile, self.floor_every = float(floor_quantile), int(floor_every)
        self.floor_clip, self.per_sample_rho = bool(floor_clip), bool(per_sample_rho)
        uses_dual = sample_mode == "single" and tv_target != "closed_form"
        if uses_dual:
            self.dual_network = (
                as_network(dual_network, squeeze=True)
                if dual_network is not None
                else DualNetwork(self.feature_dim, self.action_dim, value_scale=self.value_scale)
            )
        elif dual_network is not None:
            raise ValueError(
                "dual_network is only used with sample_mode='single' and a dual tv_target "
                f"(got sample_mode={sample_mode!r}, tv_target={tv_target!r})"
            )
        else:
            self.dual_network = None
        # The fixed state sample of tv_floor="state_sample" (drawn from its own generator, so the
        # loss's stream of random numbers is the same for every floor), with fixed decoder latents.
        self._floor_value: float | None = None
        self._floor_age = 0
        if sample_mode == "single" and tv_floor == "state_sample":
            g = torch.Generator().manual_seed(int(kwargs.get("seed", 0)) + 0x5EED)
            box = self.observation_box
            u = torch.rand(int(floor_states), self.observation_dim, generator=g) * 2.0 - 1.0
            states = box.unnormalize(u)
            # non-persistent buffers: they follow loss.to(device) and stay out of the state dict
            self.register_buffer("_floor_features", self.features(states), persistent=False)
            n_lat = int(floor_states) * self.num_target_actions
            self.register_buffer("_floor_latents", self.vae_network.sample_latent((n_lat,), g, self._floor_features),
                                 persistent=False)

    @property
    def in_keys(self) -> list[NestedKey]:
        """The FQI keys, plus the per-sample radius key when ``per_sample_rho``."""
        keys = super().in_keys
        return keys + [self.tensor_keys.rho] if self.per_sample_rho else keys

    def _radius(self, td: TensorDictBase) -> float | Tensor:
        """The constant rho, or rho(s, a) of shape [B] read (and range-checked) from the batch."""
        if not self.per_sample_rho:
            return self.rho
        rho = self._get(td, self.tensor_keys.rho, "per-sample radii rho(s, a)")
        if rho.shape not in ((*td.batch_size,), (*td.batch_size, 1)):
            raise ValueError(f"per-sample rho must have shape [B] or [B, 1], got {tuple(rho.shape)}")
        return check_rho(rho.reshape(td.batch_size), self.divergence, "per-sample rho")

    def _target(self, td: TensorDictBase, obs: Tensor, action: Tensor) -> tuple[Tensor, dict]:
        y = self._backups(td)
        rho = self._radius(td)
        if self.sample_mode == "k_samples":
            robust = worst_case_expectation(y, rho, self.divergence)
            return robust, {"nominal": y.mean(-1)}
        eta = self.dual_network(obs, action).detach() if self.dual_network is not None else None
        floor = self._floor(y)
        robust = tv_sample_target(y, floor, rho, self.tv_target, eta)
        return robust, {"nominal": y, "y": y, "floor": floor, "rho": rho}

    def _floor(self, y: Tensor) -> Tensor:
        """m of single-sample mode (``tv_floor``); the state-sample estimate ages by one update."""
        if self.tv_floor == "batch":
            return y.min()
        if self.tv_floor == "zero":
            return torch.zeros((), dtype=y.dtype, device=y.device)
        if self._floor_value is None or self._floor_age >= self.floor_every:
            self.refresh_floor()
        self._floor_age += 1
        return torch.tensor(self._floor_value, dtype=y.dtype, device=y.device)

    @torch.no_grad()
    def state_sample_floor(self) -> float:
        """gamma * q_alpha(V(s_j)) over the fixed uniform state sample, with the current target nets.

        With ``floor_clip`` the quantile is first projected onto [0, 1 / (1 - gamma)].

        Raises:
            ValueError: the loss was not built with ``tv_floor="state_sample"`` (single-sample mode).
        """
        if not hasattr(self, "_floor_features"):
            raise ValueError("state_sample_floor needs sample_mode='single' and tv_floor='state_sample'")
        v = self._next_state_value(self._floor_features, self.num_target_actions, self._floor_latents)
        q = torch.quantile(v.double(), self.floor_quantile)
        return self.gamma * float(clip_to_value_range(q, self.gamma) if self.floor_clip else q)

    def refresh_floor(self) -> None:
        """Recomputes the state-sample floor m now (it then ages ``floor_every`` updates)."""
        self._floor_value = self.state_sample_floor()
        self._floor_age = 0

    def get_extra_state(self) -> dict:
        """FQILoss's extra state plus the state-sample floor m and its age (for exact resumes)."""
        return {**super().get_extra_state(), "floor_value": self._floor_value, "floor_age": self._floor_age}

    def set_extra_state(self, state: dict) -> None:
        """Restores :meth:`get_extra_state` (states saved without the floor entries reset it)."""
        super().set_extra_state(state)
        self._floor_value = state.get("floor_value")
        self._floor_age = int(state.get("floor_age", 0))

    def _extra_losses(self, td: TensorDictBase, obs: Tensor, action: Tensor, aux: dict) -> dict:
        out = {"nominal_target_value": aux["nominal"].mean()}
        if self.sample_mode == "single":
            out["tv_floor_value"] = torch.as_tensor(aux["floor"], dtype=aux["y"].dtype).detach()
        if self.dual_network is not None:
            y, floor, rho = aux["y"], aux["floor"], aux["rho"]
            eta = self.dual_network(obs, action)
            # Negated functional TV dual, scaled by 1/(1 - gamma) so its gradients are O(1).
            objective = eta - (eta - y).clamp_min(0.0) - rho * (eta - floor).clamp_min(0.0)
            out["loss_dual"] = -objective.mean() / self.value_scale
            out["dual_value"] = eta.detach().mean()
        return out
