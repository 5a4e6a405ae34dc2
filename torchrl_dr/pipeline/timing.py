"""Wall time and peak resident memory of a block of code (the run's own timing log).

Peak RSS of a block is sampled by a background thread from ``/proc/self/statm`` (Linux) every
``interval`` seconds, together with the process high-water mark ``ru_maxrss`` when the block
started fresh; the larger of the sampled maximum and the current RSS at exit is reported.
"""

from __future__ import annotations

import os
import resource
import threading
import time
from types import TracebackType

__all__ = ["StageTimer", "current_rss_mb", "process_peak_rss_mb", "GROUP_FIELD"]

#: the ``timings.json`` field of a run of a stacked group (its index and S); the name it has always had
GROUP_FIELD = "vectorized_group"

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def current_rss_mb() -> float:
    """Current resident set size of this process in MB (0 where /proc is unavailable)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * _PAGE / 2**20
    except OSError:
        return 0.0


def process_peak_rss_mb() -> float:
    """Peak resident set size of this process since it started, in MB (``ru_maxrss``)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class StageTimer:
    """Context manager measuring wall time and peak RSS of its block.

    Args:
        interval: seconds between RSS samples.

    Attributes:
        wall_s: wall-clock seconds of the block (set on exit).
        cpu_s: CPU seconds of the whole process during the block, all threads (set on exit);
            on a shared machine ``cpu_s`` measures the work, ``wall_s`` also the waiting.
        peak_rss_mb: largest RSS seen during the block in MB (set on exit).
    """

    def __init__(self, interval: float = 0.05) -> None:
        if not interval > 0:
            raise ValueError(f"interval must be > 0 seconds, got {interval}")
        self.interval = interval
        self.wall_s = 0.0
        self.cpu_s = 0.0
        self.peak_rss_mb = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _sample(self) -> None:
        while not self._stop.wait(self.interval):
            self.peak_rss_mb = max(self.peak_rss_mb, current_rss_mb())

    def __enter__(self) -> StageTimer:
        self.peak_rss_mb = current_rss_mb()
        self._t0 = time.perf_counter()
        self._c0 = time.process_time()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.wall_s = time.perf_counter() - self._t0
        self.cpu_s = time.process_time() - self._c0
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak_rss_mb = max(self.peak_rss_mb, current_rss_mb())
