"""The adversary's finite model sets of the ``"delta"`` and ``"gain"`` targets.

Pure tensor functions of the radius rho, shared by robust FVI
(:class:`~torchrl_dr.planners.fvi.RobustFittedValueIteration`, which re-exports them) and the
scenario CEM policy (:class:`~torchrl_dr.planners.policies.ModelCEMPolicy`).
"""

from __future__ import annotations

import torch

__all__ = ["delta_factors", "gain_factors"]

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
