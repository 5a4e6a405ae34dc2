"""Robust FVI on a learned GP: the finite action grid, the uniform state sampler over S, and
:func:`planner_from_gp`, which composes them with the GP and the simulator's task.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import torch

from torchrl_dr.planners.fvi import RobustFittedValueIteration
from torchrl_dr.planners.values import ValueFunction

if TYPE_CHECKING:
    from torchrl_dr.envs.simulator import Simulator
    from torchrl_dr.models.gp import GPDynamicsModel

__all__ = ["action_grid", "uniform_state_sampler", "planner_from_gp"]

_DTYPE = torch.float64


def action_grid(low: Sequence[float] | torch.Tensor, high: Sequence[float] | torch.Tensor, num: int) -> torch.Tensor:
    """Regular grid of ``num`` points per action dimension over the action box, [num^da, da].

    Args:
        low: action lower bounds [da].
        high: action upper bounds [da].
        num: points per dimension (>= 2).

    Returns:
        The Cartesian-product grid (float64).
    """
    low = torch.as_tensor(low, dtype=_DTYPE).reshape(-1)
    high = torch.as_tensor(high, dtype=_DTYPE).reshape(-1)
    if num < 2:
        raise ValueError(f"num must be >= 2, got {num}")
    axes = [torch.linspace(float(lo), float(hi), num, dtype=_DTYPE) for lo, hi in zip(low, high)]
    return torch.cartesian_prod(*axes).reshape(-1, low.numel())


def uniform_state_sampler(
    low: Sequence[float] | torch.Tensor, high: Sequence[float] | torch.Tensor
) -> Callable[[int, torch.Generator], torch.Tensor]:
    """A sampler of states uniform in the box [low, high] (float64)."""
    low = torch.as_tensor(low, dtype=_DTYPE).reshape(-1)
    high = torch.as_tensor(high, dtype=_DTYPE).reshape(-1)

    def sample(n: int, generator: torch.Generator) -> torch.Tensor:
        return low + (high - low) * torch.rand(n, low.numel(), generator=generator, dtype=_DTYPE)

    return sample


def planner_from_gp(
    model: GPDynamicsModel,
    sim: Simulator,
    value_fn: ValueFunction,
    num_actions: int = 11,
    device: str | torch.device | None = None,
    **kwargs: Any,
) -> RobustFittedValueIteration:
    """Robust FVI on a :class:`torchrl_dr.models.GPDynamicsModel` for a simulator's task.

    The nominal model is N(mu_n(s, a), Sigma) with Sigma^{1/2} the GP noise std mapped to state
    units (noise_std * (high - low) / 2); reward, reward bounds, angle dims, the state box (for the
    projection), s_0 and the horizon come from the simulator; states over S are drawn by
    ``sim.sample_state_space`` (uniform over the box, physically consistent for Reacher); the
    action set is a regular grid. The simulator is never queried.

    The planner (and ``value_fn``) is moved to ``device``, by default the GP's: the GP is called
    with tensors of its own device, and the simulator's reward with tensors of that device too.

    Args:
        model: the learned GP (mu_n, sigma_n).
        sim: the simulator (known reward, bounds, angle dims).
        value_fn: the value function V.
        num_actions: grid points per action dimension.
        device: where the planner runs (None: ``model.device``; it must be the model's device).
        **kwargs: further :class:`RobustFittedValueIteration` arguments (gamma, divergence, rho, ...).

    Returns:
        The planner, on ``device``.

    Raises:
        ValueError: ``device`` is not the model's device.
    """
    model_device = model.noise_std.device
    dev = model_device if device is None else torch.empty(0, device=device).device  # "cuda" -> "cuda:0"
    if dev != model_device:
        raise ValueError(f"device={str(dev)!r} is not the GP's device {str(model_device)!r}; move the model there "
                         "first (model.to(device)): the planner calls it with tensors of its own device")
    s_low, s_high = sim.state_bounds
    a_low, a_high = sim.action_bounds
    half = (torch.as_tensor(s_high, dtype=_DTYPE) - torch.as_tensor(s_low, dtype=_DTYPE)) / 2
    noise = model.noise_std.detach().to("cpu", _DTYPE) * half

    def dynamics(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return model.predict(s, a, return_std=False)[0]

    def epistemic_std(s: torch.Tensor, a: torch.Tensor, return_mean: bool = False):
        mean, std = model.predict(s, a, return_std=True)
        return (mean, std) if return_mean else std

    def states_over_s(n: int, generator: torch.Generator) -> torch.Tensor:
        return sim.sample_state_space(n, generator=generator).to(_DTYPE)

    def initial(n: int, generator: torch.Generator) -> torch.Tensor:
        return sim.sample_initial_state(n, generator=generator).to(_DTYPE)

    kwargs.setdefault("angle_dims", tuple(sim.angle_dims))
    kwargs.setdefault("state_bounds", (s_low, s_high))
    kwargs.setdefault("epistemic_std", epistemic_std)
    kwargs.setdefault("initial_state_sampler", initial)
    kwargs.setdefault("horizon", int(sim.horizon))
    return RobustFittedValueIteration(
        dynamics, noise, sim.reward, tuple(sim.reward_bounds), states_over_s,
        action_grid(a_low, a_high, num_actions), value_fn, **kwargs,
    ).to(dev)
