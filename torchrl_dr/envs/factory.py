"""Simulators by name: :func:`make_simulator` and the :data:`SIMULATORS` table (a view of the registry)."""

from __future__ import annotations

from torchrl_dr import registry
from torchrl_dr.envs.simulator import Simulator

__all__ = ["SIMULATORS", "make_simulator"]

#: simulator name -> class, a view of :data:`torchrl_dr.registry.SYSTEMS`.
SIMULATORS: dict[str, type[Simulator]] = {name: s.simulator_cls for name, s in registry.SYSTEMS.items()}


def make_simulator(name: str, **params: float) -> Simulator:
    """Builds a simulator (generative model) by name.

    Args:
        name: a registered simulator (:data:`torchrl_dr.registry.SYSTEMS`: ``"pendulum"``,
            ``"cartpole"``, ``"reacher"``).
        **params: physical-constant overrides (knobs), plus ``noise_std``, ``dtype`` and ``start``
            (an explicit start distribution, :class:`~torchrl_dr.envs.start.StartDistribution` or its
            mapping form).

    Returns:
        The :class:`Simulator`.

    Raises:
        ValueError: on an unknown name or invalid knob.
    """
    return registry.system(name).simulator_cls(**params)
