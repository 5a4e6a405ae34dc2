"""The GP hyperparameters per system, re-exported from :mod:`torchrl_dr.gp_hyperparams`.

The tables live at the bottom of the package, next to :mod:`torchrl_dr.registry` (which reads
them), so that the registry imports nothing above it; this module keeps the old import path.
"""

from torchrl_dr.gp_hyperparams import (  # noqa: F401
    CARTPOLE,
    HYPERPARAMS,
    PENDULUM,
    REACHER,
    REACHER_FIT,
    REACHER_PUBLISHED,
    REACHER_SOURCE,
)

__all__ = ["HYPERPARAMS", "REACHER_FIT", "REACHER_PUBLISHED", "REACHER_SOURCE"]
