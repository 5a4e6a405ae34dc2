"""Hydra plugin of torchrl_dr: the ``stacked`` sweeper (``hydra/sweeper: stacked``).

Hydra discovers it as a module of the ``hydra_plugins`` namespace package (shipped in the
torchrl_dr wheel) and instantiates plugin classes defined in that package only; the logic is
:class:`torchrl_dr.sweeps.StackedSweepMixin` (see :mod:`torchrl_dr.sweeps`).
"""

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

from torchrl_dr.sweeps import StackedSweeperConf, StackedSweepMixin, register_sweeper_config

__all__ = ["StackedSweeper", "StackedSweeperConf"]


class StackedSweeper(StackedSweepMixin, BasicSweeper):
    """Hydra's basic sweeper; with ``stack=[...]`` the jobs differing only in those keys run as one job."""


register_sweeper_config()
