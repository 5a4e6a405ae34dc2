"""Angle arithmetic shared by the simulators, the GP world model and the planners."""

from __future__ import annotations

import math

import torch

__all__ = ["wrap_angle"]


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Wraps angles to [-π, π).

    Args:
        x: angles in radians, any shape.

    Returns:
        ``x`` shifted by a multiple of 2π into [-π, π).
    """
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi
