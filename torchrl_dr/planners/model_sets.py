"""The adversary's finite model sets of the ``"delta"`` and ``"gain"`` targets.

:func:`delta_factors` and :func:`gain_factors` are pure tensor functions of the radius rho, shared
by robust FVI (:class:`~torchrl_dr.planners.fvi.RobustFittedValueIteration`) and the scenario CEM
policy (:class:`~torchrl_dr.planners.policies.ModelCEMPolicy`); :class:`ModelSetAtoms`, a base of
the planner, turns them into next-state atoms on the planner's model (its ``project``,
``dynamics``, ``passive_action``, ``angle_dims`` and ``device``).
"""

from __future__ import annotations

import torch

from torchrl_dr.angles import wrap_angle

__all__ = ["delta_factors", "gain_factors", "ModelSetAtoms"]

_DTYPE = torch.float64


def delta_factors(ds: int, rho: float | torch.Tensor) -> torch.Tensor:
    """The adversary's per-dimension factors of the ``"delta"`` target, [..., 2 ds + 3, ds].

    The vertices {1, 1 + rho e_i, 1 - rho e_i (i < ds), 1 + rho 1, 1 - rho 1} of the box
    [1 - rho, 1 + rho]^ds: the nominal change, each dimension alone scaled up / down, and all of
    them together.

    Args:
        ds: state dimension (>= 1).
        rho: the radius, a float or a tensor [...] of per-(s, a) radii, in (0, 1].

    Returns:
        The factors (float64); row 0 is the nominal (all ones).
    """
    if ds < 1:
        raise ValueError(f"ds must be >= 1, got {ds}")
    eye = torch.eye(ds, dtype=_DTYPE)
    ones = torch.ones(1, ds, dtype=_DTYPE)
    dirs = torch.cat([torch.zeros(1, ds, dtype=_DTYPE), eye, -eye, ones, -ones])  # [2 ds + 3, ds]
    rho_t = torch.as_tensor(rho, dtype=_DTYPE)
    return 1.0 + rho_t[..., None, None] * dirs


def gain_factors(rho: float | torch.Tensor) -> torch.Tensor:
    """The adversary's actuator gains of the ``"gain"`` target, [..., 3]: {1, 1 + rho, 1 - rho}.

    Args:
        rho: the radius, a float or a tensor [...] of per-(s, a) radii, in (0, 1].

    Returns:
        The gains (float64); entry 0 is the nominal (1).
    """
    rho_t = torch.as_tensor(rho, dtype=_DTYPE)
    return 1.0 + rho_t[..., None] * torch.tensor([0.0, 1.0, -1.0], dtype=_DTYPE)


class ModelSetAtoms:
    """The next-state atoms of the ``"delta"`` and ``"gain"`` model sets (a base of the planner)."""

    def delta_atoms(self, state: torch.Tensor, mean: torch.Tensor, rho: float | torch.Tensor) -> torch.Tensor:
        """Next-state atoms of the ``"delta"`` target: proj_S(s + d * (mu_n(s, a) - s)) per factor row d.

        Args:
            state: s [..., ds].
            mean: the nominal next state mu_n(s, a) [..., ds] (angle dims may be wrapped: the change
                is taken modulo 2 pi on them).
            rho: the radius, a float or a tensor [...] (per (s, a)).

        Returns:
            The atoms [..., 2 ds + 3, ds] (row 0: the projected nominal mean).
        """
        factors = delta_factors(state.shape[-1], rho).to(self.device)  # [(...,) D, ds]
        return self.scaled_step(state[..., None, :], mean[..., None, :], factors)

    def gain_atoms(self, state: torch.Tensor, mean: torch.Tensor, rho: float | torch.Tensor,
                   passive: torch.Tensor | None = None) -> torch.Tensor:
        """Next-state atoms of the ``"gain"`` target: proj_S(mu_n(s, a_0) + c (mu_n(s, a) - mu_n(s, a_0))).

        Args:
            state: s [..., ds].
            mean: the nominal next state mu_n(s, a) [..., ds] (the action's effect is taken modulo
                2 pi on angle dims).
            rho: the radius, a float or a tensor [...] (per (s, a)).
            passive: mu_n(s, a_0), broadcast against ``mean`` (default: computed from ``state``; pass
                it to predict it once per state when ``state`` repeats s over an action set).

        Returns:
            The atoms [..., 3, ds] for the gains {1, 1 + rho, 1 - rho} (row 0: the projected nominal mean).
        """
        if passive is None:
            passive = self.dynamics(state, self.passive_action.expand(*state.shape[:-1], -1))
        passive = passive.to(_DTYPE)  # mu_n(s, a_0) [..., ds]
        gains = gain_factors(rho).to(self.device)  # [(...,) 3]
        return self.scaled_step(passive[..., None, :], mean[..., None, :], gains[..., None])

    def scaled_step(self, state: torch.Tensor, mean: torch.Tensor, factors: torch.Tensor) -> torch.Tensor:
        """proj_S(s + d * (mu - s)): the predicted change rescaled per dimension by the factors d.

        The change is taken modulo 2 pi on angle dims. Shared by the ``"delta"`` and ``"gain"``
        targets (for ``"gain"`` the base point is mu_n(s, a_0) instead of s) and the scenario CEM
        (:class:`~torchrl_dr.planners.policies.ModelCEMPolicy` with ``scenario_rho``).

        Args:
            state: s [..., ds].
            mean: mu_n(s, a) [..., ds] (broadcast against ``state``).
            factors: d, broadcast against both (e.g. [D, ds] rows of :func:`delta_factors`).

        Returns:
            The projected next states (float64), of the broadcast shape.
        """
        change = mean.to(_DTYPE) - state.to(_DTYPE)
        if self.angle_dims:
            idx = list(self.angle_dims)
            change[..., idx] = wrap_angle(change[..., idx])
        return self.project(state.to(_DTYPE) + factors.to(change.device, _DTYPE) * change)
