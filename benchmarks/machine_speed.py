"""How fast this (shared, virtual) machine is right now: helpers the benchmarks report beside their rates.

On a VM the same code runs up to about 2x slower from one ten-minute window to the next (another
tenant on the host), while ``os.getloadavg`` only sees this guest. Two probes that a benchmark
takes before and after its own timing, in the same run, say which window its rates come from:

* :func:`matmul_gflops`: the rate of ``torch.mm`` of two n x n float32 matrices at the current
  thread count (the arithmetic the SAC update spends most of its time in);
* :class:`CpuSteal`: the share of this guest's CPU time the hypervisor reports as stolen
  (``/proc/stat``'s ``steal`` column; 0 where the hypervisor reports none).

Not a benchmark itself (no JSON of its own): ``bench_reacher_sac.py`` and ``profile_sac_update.py``
import it.
"""

from __future__ import annotations

import time

import torch

__all__ = ["matmul_gflops", "CpuSteal"]


def matmul_gflops(n: int = 256, min_time: float = 0.5) -> float:
    """GFLOP/s of ``torch.mm`` of two n x n float32 matrices, timed for at least ``min_time`` seconds.

    Raises:
        ValueError: ``n`` < 1 or ``min_time`` <= 0.
    """
    if n < 1 or not min_time > 0:
        raise ValueError(f"expected n >= 1 and min_time > 0, got n={n}, min_time={min_time}")
    a, b = torch.randn(n, n), torch.randn(n, n)
    out = torch.empty(n, n)
    for _ in range(20):
        torch.mm(a, b, out=out)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_time:
        torch.mm(a, b, out=out)
        calls += 1
    return 2 * n**3 * calls / (time.perf_counter() - t0) / 1e9


def _cpu_jiffies() -> tuple[int, int] | None:
    """(total, steal) jiffies of all CPUs since boot, or None where ``/proc/stat`` is unreadable."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 9:
        return None
    values = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    return sum(values), values[7]


class CpuSteal:
    """Context manager: the share of CPU time stolen by the hypervisor during its block.

    Attributes:
        fraction: steal / total jiffies of all CPUs over the block (set on exit; None where
            ``/proc/stat`` is unreadable or no jiffy passed).
    """

    def __init__(self) -> None:
        self.fraction: float | None = None
        self._start: tuple[int, int] | None = None

    def __enter__(self) -> "CpuSteal":
        self._start = _cpu_jiffies()
        return self

    def __exit__(self, *exc: object) -> None:
        end = _cpu_jiffies()
        if self._start is not None and end is not None and end[0] > self._start[0]:
            self.fraction = (end[1] - self._start[1]) / (end[0] - self._start[0])
