"""Per-stage seeds: one seed for each named part of a run, derived from the run's master seed.

A leaf (it imports nothing of the package): the pipeline's stages and the planners' fits draw their
seeds from :func:`stage_seed`, so a stage's random numbers depend only on the master seed and the
stage's name, never on which stages ran before it.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

__all__ = ["stage_seed"]


def stage_seed(seed: int, *parts: Any) -> int:
    """A seed for one stage derived from the run's master seed and the stage's identity.

    Args:
        seed: master seed of the run.
        *parts: names that identify the stage (e.g. ``"sac", "true"``).

    Returns:
        A non-negative int below 2**31.
    """
    blob = json.dumps([int(seed), *[str(p) for p in parts]]).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:4], "little") & 0x7FFFFFFF
