"""Summary statistics of the experiments: mean ± standard error, and the method order.

One home for the numbers every table and plot reports (``torchrl_dr.eval.report``, the
``results/`` analysis scripts, the examples): the sample mean, the standard error of the mean
(s.e. = sample standard deviation / sqrt(n), the sample std with Bessel's correction), and the
order of the methods (:func:`torchrl_dr.registry.method_order`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from torchrl_dr.registry import method_order, method_sort_key

__all__ = ["mean_se", "sort_methods", "method_order", "method_sort_key"]


def mean_se(values: Iterable[float], single: float = 0.0) -> tuple[float, float]:
    """Sample mean and standard error of the mean.

    Args:
        values: the samples (episode returns, or per-seed means); at least one.
        single: the standard error reported for a single sample (0.0 for episode tables,
            ``float("nan")`` where one seed means "unknown").

    Returns:
        ``(mean, se)`` with ``se = sqrt(sum((x - mean)^2) / (n - 1) / n)`` (``single`` when n = 1).

    Raises:
        ValueError: no values.
    """
    xs = [float(x) for x in values]
    n = len(xs)
    if n == 0:
        raise ValueError("mean_se needs at least one value, got none")
    mean = math.fsum(xs) / n
    if n == 1:
        return mean, float(single)
    var = math.fsum((x - mean) ** 2 for x in xs) / (n - 1)
    return mean, math.sqrt(var / n)


def sort_methods(labels: Iterable[str]) -> list[str]:
    """Method labels in table order (registered ones first, in registry order; others by name)."""
    return sorted(set(labels), key=method_sort_key)
