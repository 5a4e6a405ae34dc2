"""The world-model interface the learned env drives: a Gaussian model of the normalised state delta.

:class:`~torchrl_dr.envs.GPModelEnv` accepts any TensorDict world model (``observation``,
``action`` -> ``("next", "observation")``). A model that also declares this interface (the GP,
:class:`torchrl_dr.models.GPDynamicsModel`) gets the env's fast paths: the mean / sampled step,
K next-state samples and the epistemic variance, computed from :meth:`posterior` on normalised
inputs. The interface lives here, below the models, so that the env knows the contract and not
the GP: the models implement it, the env reads it.
"""

from __future__ import annotations

import torch

__all__ = ["GaussianDeltaModel"]


class GaussianDeltaModel:
    """A world model N(mu(x), sigma^2) of the normalised state delta y at normalised inputs x = [s~, a~].

    A subclass (a ``torch.nn.Module``) provides the attributes and methods below; it declares the
    interface by inheriting it (the env's fast paths check ``isinstance``, so a module that only
    wraps such a model, e.g. a ``TensorDictModule``, takes the general TensorDict path).

    Attributes:
        state_dim: d_s.
        action_dim: d_a.
        num_pending: observations whose targets are not set yet (the mean is undefined while > 0).
        noise_std: the observation-noise std [d_s] of the delta (normalised units).
        state_low, state_high: the state box [d_s] of the normalisation.
        action_low, action_high: the action box [d_a] (actions are clipped to it).
    """

    state_dim: int
    action_dim: int
    num_pending: int
    noise_std: torch.Tensor
    state_low: torch.Tensor
    state_high: torch.Tensor
    action_low: torch.Tensor
    action_high: torch.Tensor

    def normalize_input(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """x = [s~, a~] in [-1, 1]^(d_s + d_a) for states [..., d_s] and actions [..., d_a]."""
        raise NotImplementedError

    def denormalize_delta(self, state: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """s' = s + y (s_high - s_low) / 2 (angles wrapped) for normalised deltas y [..., d_s]."""
        raise NotImplementedError

    def posterior(self, x: torch.Tensor, return_var: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Mean [..., d_s] and (if ``return_var``) variance [..., d_s] of y at x, else ``(mean, None)``."""
        raise NotImplementedError
