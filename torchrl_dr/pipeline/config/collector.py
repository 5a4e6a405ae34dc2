"""Schema of the ``collector`` group (MVR data collection, Algorithm 1) and its checks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from torchrl_dr.pipeline.config.checks import at_least, choice

__all__ = ["CollectorConfig", "validate_collector_choices", "validate_collector_sizes"]


@dataclass
class CollectorConfig:
    """MVR data collection (Algorithm 1 of the paper, :class:`torchrl_dr.collectors.MVRCollector`).

    Attributes:
        strategy: ``mvr`` (argmax_(s,a) ||sigma_(i-1)(s, a)||_2) or ``random`` (uniform queries).
        budget: n, number of true-simulator queries.
        num_candidates: size m of the uniform candidate pool in the normalised box.
        queries_per_batch: points picked per round (q; 1 = the sequential Algorithm 1).
        pool_refresh_every: draw a fresh pool after this many queries (None: one fixed pool).
        refine_top: gradient-refine the best candidates (0 = off).
        refine_steps: Adam steps of the refinement.
    """

    strategy: str = "mvr"
    budget: int = 60
    num_candidates: int = 1000
    queries_per_batch: int = 1
    pool_refresh_every: Optional[int] = None
    refine_top: int = 0
    refine_steps: int = 20


def validate_collector_choices(cfg: Any) -> None:
    """``collector.strategy`` is one of :data:`torchrl_dr.collectors.mvr.STRATEGIES`."""
    choice("collector.strategy", cfg.collector.strategy)


def validate_collector_sizes(cfg: Any) -> None:
    """The budget, pool and batch sizes >= 1; the refinement's counts >= 0."""
    col = cfg.collector
    for name in ("budget", "num_candidates", "queries_per_batch"):
        at_least(f"collector.{name}", getattr(col, name), 1)
    at_least("collector.refine_top", col.refine_top, 0)
    at_least("collector.refine_steps", col.refine_steps, 0)
    if col.pool_refresh_every is not None:
        at_least("collector.pool_refresh_every", col.pool_refresh_every, 1)
