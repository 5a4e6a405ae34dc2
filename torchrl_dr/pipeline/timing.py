"""Wall time and peak resident memory of a block of code (the run's own timing log).

Peak RSS of a block is sampled by a background thread from ``/proc/self/statm`` (Linux) every
``interval`` seconds, together with the process high-water mark ``ru_maxrss`` when the block
started fresh; the larger of the sampled maximum and the current RSS at exit is reported.

The same thread can report the block's cost so far (``heartbeat``), so that a process killed
inside the block (SIGKILL, the end of a machine's lease) still leaves what it had spent: the
artefact store sums those records over a resumed stage's attempts.
"""

from __future__ import annotations

import os
import resource
import threading
import time
from collections.abc import Callable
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
        heartbeat: called as ``heartbeat(wall_s, cpu_s, peak_rss_mb)`` with the block's cost so
            far: once on entry and then every ``heartbeat_every`` seconds, from the sampling
            thread (None: never). An ``OSError`` it raises is kept in :attr:`heartbeat_error`
            and stops the heartbeats; the block goes on.
        heartbeat_every: seconds between heartbeats.

    Attributes:
        wall_s: wall-clock seconds of the block (set on exit).
        cpu_s: CPU seconds of the whole process during the block, all threads (set on exit);
            on a shared machine ``cpu_s`` measures the work, ``wall_s`` also the waiting.
        peak_rss_mb: largest RSS seen during the block in MB (set on exit).
        heartbeat_error: the ``OSError`` that stopped the heartbeats, or None.
    """

    def __init__(self, interval: float = 0.05,
                 heartbeat: Callable[[float, float, float], None] | None = None,
                 heartbeat_every: float = 10.0) -> None:
        if not interval > 0:
            raise ValueError(f"interval must be > 0 seconds, got {interval}")
        if not heartbeat_every > 0:
            raise ValueError(f"heartbeat_every must be > 0 seconds, got {heartbeat_every}")
        self.interval = interval
        self.heartbeat = heartbeat
        self.heartbeat_every = heartbeat_every
        self.heartbeat_error: OSError | None = None
        self.wall_s = 0.0
        self.cpu_s = 0.0
        self.peak_rss_mb = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _beat(self) -> None:
        if self.heartbeat is None or self.heartbeat_error is not None:
            return
        try:
            self.heartbeat(time.perf_counter() - self._t0, time.process_time() - self._c0, self.peak_rss_mb)
        except OSError as err:
            self.heartbeat_error = err

    def _sample(self) -> None:
        next_beat = time.perf_counter() + self.heartbeat_every
        while not self._stop.wait(self.interval):
            self.peak_rss_mb = max(self.peak_rss_mb, current_rss_mb())
            if time.perf_counter() >= next_beat:
                self._beat()
                next_beat = time.perf_counter() + self.heartbeat_every

    def __enter__(self) -> StageTimer:
        self.peak_rss_mb = current_rss_mb()
        self._t0 = time.perf_counter()
        self._c0 = time.process_time()
        self._beat()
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
