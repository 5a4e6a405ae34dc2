"""Where each stage of a run stands, read from its artefact store; nothing is run, locked or written.

A long run (a day of SAC at the paper's budgets) is resumed by relaunching it, and between
relaunches its only trace is the store: a finished stage is ``<stage>-<hash>/`` with its
``meta.json``; a started one has ``<stage>-<hash>.work/`` with its checkpoints, its CSV logs and one
cost record per attempt (:mod:`torchrl_dr.pipeline.artefacts`); a running one also holds the
store's lock ``.<stage>-<hash>.lock``, which records its pid and host. :func:`run_status` reads
these for every stage a run of a config plans (:func:`~torchrl_dr.pipeline.runner.list_plans`), and
:func:`format_status` prints them as a table.

Progress is the last step the stage's CSV logs hold against the budget its key names: the SAC
stages log environment steps, the offline stages updates. A stage that logs nothing (the MVR
collector, the datasets, the planners) shows its state and the time spent only.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from torchrl_dr.pipeline.artefacts import artefact_paths, attempt_records, holder_words, lock_file, lock_holder
from torchrl_dr.pipeline.config import Config
from torchrl_dr.pipeline.runner import as_config, list_plans
from torchrl_dr.pipeline.stages import StagePlan

__all__ = ["StageStatus", "stage_status", "run_status", "format_status", "STATES"]

#: the states of a stage, in the order a run goes through them; ``damaged``: its ``meta.json`` cannot
#: be read, so the next run moves it aside and recomputes it
STATES = ("not started", "stopped", "running", "done", "damaged")


@dataclass(frozen=True)
class StageStatus:
    """Where one planned stage stands.

    Attributes:
        name: the plan's name (``behavior_model``, ``dataset_model@0.3``, ``mvr_rfqi``, ...).
        artefact: its directory name in the store, ``<stage>-<hash>``.
        state: one of :data:`STATES`: ``done`` (its artefact exists), ``running`` (a live process on
            this host holds its lock; on another host: the lock's holder is named and trusted),
            ``stopped`` (started, with no live holder: a relaunch resumes it), ``not started``,
            ``damaged`` (its ``meta.json`` cannot be read: the next run recomputes it).
        step: the last step its CSV logs hold (SAC: environment steps; offline: updates), or None.
        total: the budget its key names for that step, or None.
        unit: what ``step`` counts (``steps`` / ``updates``), or None.
        spent_s: wall seconds spent on it: a finished stage's ``meta.json`` ``wall_s``, else the sum
            over its attempts' cost records so far (a running attempt's is at most one heartbeat old).
        attempts: the attempts that left a cost record (a finished stage: its ``attempts``).
        checkpoint_at: the local time its newest checkpoint file was written (``*.pt``), or None.
        holder: the lock's holder in words (``pid 123 on host 'vm' since ...``) while running.
        unreadable_records: cost records that could not be read (a link, damaged): ``spent_s``
            leaves them out, a lower bound.
    """

    name: str
    artefact: str
    state: str
    step: int | None = None
    total: int | None = None
    unit: str | None = None
    spent_s: float = 0.0
    attempts: int = 0
    checkpoint_at: str | None = None
    holder: str | None = None
    unreadable_records: int = 0

    @property
    def left_s(self) -> float | None:
        """The wall seconds a started stage still needs at its mean rate so far
        (``spent_s / step`` per step, every attempt and a resumed attempt's rebuilding included),
        or None when it is not started, done, has no logged step or cost yet, or a cost record
        could not be read (its spent time is then only a lower bound)."""
        if (self.state not in ("running", "stopped") or not self.step or self.total is None
                or not self.spent_s > 0 or self.unreadable_records):
            return None
        return max(self.total - self.step, 0) * self.spent_s / self.step


def _budget(plan: StagePlan) -> tuple[int, str] | None:
    """The budget a stage's key names for the step its CSV logs count, with the step's unit."""
    key = plan.key
    if plan.stage in ("behavior_model", "baseline_true") and isinstance(key.get("steps"), int):
        return int(key["steps"]), "steps"  # a SAC stage (a CEM MPC behaviour trains nothing)
    method = key.get("method")
    if plan.stage.startswith("offline_") and isinstance(method, Mapping) and "steps" in method:
        return int(method["steps"]), "updates"
    return None


def _last_line(path: Path, tail: int = 4096) -> str:
    """The last non-empty line of a text file (read from its end: a SAC log at 10^6 steps has 2·10^4 lines)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - tail))
        lines = [ln for ln in f.read().decode(errors="replace").splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def _last_logged_step(work: Path) -> int | None:
    """The largest last step over the stage's CSV logs (``<work>/logs/**/*.csv``: ``step,value`` rows)."""
    steps = []
    for csv in (work / "logs").rglob("*.csv"):
        first = _last_line(csv).split(",", 1)[0].strip()
        try:
            steps.append(int(float(first)))
        except ValueError:
            continue  # a header or a partly written row
    return max(steps) if steps else None


def _live_holder(lock: Path) -> str | None:
    """The holder a stage's lock file records, in words, when that holder is alive; else None.

    A process on this host is alive when ``kill(pid, 0)`` finds it; a holder on another host (a
    shared store) cannot be checked from here and is taken at its word.
    """
    try:
        record = lock.read_bytes()
    except OSError:
        return None  # no lock: nobody holds it
    holder = lock_holder(record)
    if holder is None:
        return None  # being written or released: nobody is known to hold it
    pid, host, _ = holder
    if host == socket.gethostname():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass  # alive, another user's
    return holder_words(record)


def stage_status(root: Path | str, plan: StagePlan) -> StageStatus:
    """Where ``plan``'s stage stands in the store at ``root`` (read only).

    Args:
        root: the run's artefact store.
        plan: the stage's plan (:func:`~torchrl_dr.pipeline.runner.list_plans`).

    Returns:
        Its :class:`StageStatus`.
    """
    root = Path(root)
    paths = artefact_paths(root, plan.stage, plan.key)
    artefact, final, work = paths.name, paths.final, paths.work
    budget = _budget(plan)
    total, unit = budget if budget is not None else (None, None)
    meta_path = final / "meta.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
            if not isinstance(meta, dict):
                raise ValueError(f"a JSON {type(meta).__name__}, expected an object")
        except (OSError, ValueError):
            return StageStatus(plan.name, artefact, "damaged", None, total, unit)
        return StageStatus(plan.name, artefact, "done", total if budget else None, total, unit,
                           float(meta.get("wall_s", 0.0)), int(meta.get("attempts", 1)))
    if not work.is_dir():
        return StageStatus(plan.name, artefact, "not started", None, total, unit)
    unreadable: list[Path] = []
    records = attempt_records(work, lambda path, _err: unreadable.append(path))
    checkpoints = [p for p in work.glob("*.pt") if p.is_file()]
    checkpoint_at = (time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(max(p.stat().st_mtime for p in checkpoints)))
                     if checkpoints else None)
    holder = _live_holder(lock_file(root, artefact))
    return StageStatus(plan.name, artefact, "running" if holder else "stopped",
                       _last_logged_step(work) if budget else None, total, unit,
                       math.fsum(r["wall_s"] for r in records), len(records), checkpoint_at, holder, len(unreadable))


def run_status(cfg: Config | DictConfig | Mapping[str, Any], run_dir: Path | str) -> list[StageStatus]:
    """Where every stage a run of ``cfg`` in ``run_dir`` stores before its evaluation stands.

    Args:
        cfg: the run's root config (validated first, as :func:`~torchrl_dr.pipeline.runner.list_plans` does).
        run_dir: the run's directory (its store is ``artefact_dir``, else ``<run_dir>/artefacts``).

    Returns:
        One :class:`StageStatus` per plan, in the order the run computes them.
    """
    cfg = as_config(cfg)
    plans = list_plans(cfg, run_dir)
    root = Path(cfg.artefact_dir) if cfg.artefact_dir else Path(run_dir) / "artefacts"
    return [stage_status(root, plan) for plan in plans]


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h" if seconds >= 360 else f"{seconds:.0f} s"


def format_status(statuses: Sequence[StageStatus]) -> str:
    """The statuses as an aligned text table: stage, artefact, state, progress, time spent."""
    rows = [("stage", "artefact", "state", "progress", "spent")]
    for s in statuses:
        progress = ""
        if s.total is not None:
            done = "-" if s.step is None else f"{s.step:,}"
            progress = f"{done} / {s.total:,} {s.unit}"
        spent = "" if s.state in ("not started", "damaged") else _hours(s.spent_s)
        if s.attempts > 1:
            spent += f" over {s.attempts} attempts"
        if s.unreadable_records:
            spent = f"≥ {spent} ({s.unreadable_records} unreadable cost record(s) left out)"
        if s.left_s is not None:
            spent += f", about {_hours(s.left_s)} left at the mean rate so far"
        if s.checkpoint_at and s.state != "done":
            spent += f", checkpoint {s.checkpoint_at}"
        if s.holder:
            spent += f" ({s.holder})"
        rows.append((s.name, s.artefact, s.state, progress, spent))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join(("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4]).rstrip() for r in rows)
