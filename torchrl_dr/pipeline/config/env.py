"""Schema of the ``env`` group (the true, nominal simulator P^o) and its checks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Dict

from torchrl_dr.pipeline.config.checks import choice

if TYPE_CHECKING:
    from torchrl_dr.envs.simulator import Simulator

__all__ = ["EnvConfig", "nominal_simulator", "validate_env", "validate_env_choices"]


@dataclass
class EnvConfig:
    """The true (nominal) simulator P^o.

    Attributes:
        name: simulator name for :func:`torchrl_dr.envs.make_simulator`
            (``pendulum``, ``cartpole``, ``reacher``).
        params: knob overrides of the nominal model (physical constant name -> value).
        noise_std: std of the transition noise omega of the true simulator.
    """

    name: str = "pendulum"
    params: Dict[str, float] = field(default_factory=dict)
    noise_std: float = 0.0


def nominal_simulator(cfg: Any) -> Simulator:
    """The simulator ``env.name`` with ``env.params`` and ``env.noise_std``; a ``ValueError`` names the keys."""
    from torchrl_dr.envs import make_simulator

    params = {str(k): v for k, v in dict(cfg.env.params).items()}
    try:
        return make_simulator(cfg.env.name, noise_std=float(cfg.env.noise_std), **params)
    except (ValueError, TypeError) as err:
        raise ValueError(f"env.params={params!r} / env.noise_std={cfg.env.noise_std!r} for env.name="
                         f"{cfg.env.name!r}: {err}") from None


def validate_env(cfg: Any) -> None:
    """``env.params`` and ``env.noise_std`` build a simulator of ``env.name``."""
    nominal_simulator(cfg)


def validate_env_choices(cfg: Any) -> None:
    """``env.name`` names a system of :mod:`torchrl_dr.registry`."""
    choice("env.name", cfg.env.name)
