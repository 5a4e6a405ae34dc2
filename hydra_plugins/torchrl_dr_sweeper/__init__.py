"""Hydra plugin of torchrl_dr: the ``vectorized`` sweeper (``hydra/sweeper: vectorized``).

Hydra discovers it as a module of the ``hydra_plugins`` namespace package (shipped in the
torchrl_dr wheel) and instantiates plugin classes defined in that package only; the logic is
:class:`torchrl_dr.sweeps.VectorizedSweepMixin` (see :mod:`torchrl_dr.sweeps`).
"""

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

from torchrl_dr.sweeps import VectorizedSweeperConf, VectorizedSweepMixin, register_sweeper_config

__all__ = ["VectorizedSweeper", "VectorizedSweeperConf"]


class VectorizedSweeper(VectorizedSweepMixin, BasicSweeper):
    """Hydra's basic sweeper; with ``vectorize=[...]`` the jobs differing only in those keys run as one job."""


register_sweeper_config()
