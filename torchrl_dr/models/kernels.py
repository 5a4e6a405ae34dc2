"""The ARD squared-exponential kernel of the paper as a gpytorch kernel (one home).

k_l(x, x') = alpha_l^2 exp(-1/2 sum_j ((x_j - x'_j) / l_lj)^2), inputs (s, a) normalised to
[-1, 1]. Used by the ML-II fit (:mod:`torchrl_dr.models.gp_fit`, a batch of one kernel per
output) and by the information-gain calculators (:mod:`torchrl_dr.theory.information_gain`, one
kernel). :class:`~torchrl_dr.models.GPDynamicsModel` evaluates the same kernel with its own
float64 linear algebra (``GPDynamicsModel.kernel``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    import gpytorch

__all__ = ["make_ard_rbf_kernel"]


def make_ard_rbf_kernel(lengthscale: Sequence | torch.Tensor,
                        outputscale: float | Sequence[float] | torch.Tensor) -> gpytorch.kernels.ScaleKernel:
    """Builds alpha^2 exp(-0.5 sum_j ((x_j - x'_j) / l_j)^2) as a float64 gpytorch kernel.

    Args:
        lengthscale: ARD length-scales l_j [p], or a batch of them [b, p] (one kernel per output).
        outputscale: the signal variance alpha^2 (not alpha): a scalar, or [b] for a batch.

    Returns:
        ``ScaleKernel(RBFKernel(ard_num_dims=p))`` in float64 (with ``batch_shape=[b]`` for a
        batch) holding the given hyperparameters (positivity constraints: gpytorch's default).

    Raises:
        ValueError: a non-positive or non-finite length-scale or output scale, or shapes that do
            not match.
    """
    import gpytorch

    ls = torch.as_tensor(lengthscale, dtype=torch.float64)
    if ls.ndim == 0 or ls.ndim > 2 or ls.numel() == 0 or not torch.isfinite(ls).all() or bool((ls <= 0).any()):
        raise ValueError(f"lengthscale must be finite positive numbers [p] or [b, p], got {ls.tolist()}")
    batch = torch.Size(ls.shape[:-1])
    os_ = torch.as_tensor(outputscale, dtype=torch.float64).reshape(-1)
    if os_.numel() == 1 and batch.numel() > 1:
        os_ = os_.expand(batch.numel())
    if os_.numel() != max(1, batch.numel()) or not torch.isfinite(os_).all() or bool((os_ <= 0).any()):
        raise ValueError(f"outputscale must be finite positive number(s), one per kernel ({max(1, batch.numel())}), "
                         f"got {os_.tolist()}")
    base = gpytorch.kernels.RBFKernel(ard_num_dims=ls.shape[-1], batch_shape=batch)
    kernel = gpytorch.kernels.ScaleKernel(base, batch_shape=batch).double()
    kernel.base_kernel.lengthscale = ls.unsqueeze(-2)
    kernel.outputscale = os_.reshape(batch) if len(batch) else os_.reshape(())
    return kernel
