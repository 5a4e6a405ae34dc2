"""The hydra configs of ``python -m torchrl_dr.run``: the package ``torchrl_dr.conf``.

In the source tree they live in the top-level ``conf/`` (``torchrl_dr/conf`` links to it); the wheel
ships them as ``torchrl_dr/conf/`` (``[tool.setuptools.package-dir]`` in pyproject.toml).

Importing this package registers the structured schemas (:func:`torchrl_dr.config.register_configs`:
``base_config`` and ``<group>/base_<group>``) and the default sweeper
(:func:`torchrl_dr.sweeps.register_sweeper_config`: ``hydra/sweeper/stacked``) in hydra's
``ConfigStore``, which the yaml files extend. Hydra imports it when it reads ``pkg://torchrl_dr.conf``, so another project can use
these groups by adding the package to its search path::

    # my_project/conf/config.yaml
    defaults:
      - base_config
      - env: cartpole
      - _self_
    hydra:
      searchpath:
        - pkg://torchrl_dr.conf
"""

from torchrl_dr.config import register_configs
from torchrl_dr.sweeps import register_sweeper_config

register_configs()
register_sweeper_config()
