"""The experiment pipeline's config schema, re-exported from :mod:`torchrl_dr.pipeline.config`.

The schema lives in the package :mod:`torchrl_dr.pipeline.config`, one module per domain (env, model,
collector, behavior, methods, planner, algo, eval, logger, root), each with the checks of its keys.
This module keeps the old import path working: every name of its former ``__all__`` and the other
names callers import from it (``VALID_CHOICES``, ``RHO_RANGES``, ...), and the artefact-key records
(``dataset_key``, ``offline_method_key``, ``eval_key``) from :mod:`torchrl_dr.pipeline.keys`.
"""

from __future__ import annotations

from torchrl_dr.pipeline.config import *  # noqa: F401,F403
from torchrl_dr.pipeline.config import register_configs  # noqa: F401
from torchrl_dr.pipeline.keys import RADIUS_RULE_FIELDS, dataset_key, eval_key, offline_method_key  # noqa: F401
from torchrl_dr.pipeline.config.root import _validate_choices  # noqa: F401  (tests call it directly)

from torchrl_dr.pipeline import config as _package  # noqa: E402

#: the package's public names, and the key records this path has always exported
__all__ = [*_package.__all__, *(n for n in ("eval_key",) if n not in _package.__all__)]
