"""Experiment loggers from TorchRL (``torchrl.record.loggers``), built from the ``logger`` config.

:func:`make_logger` turns the ``logger`` config group (:class:`torchrl_dr.config.LoggerConfig`)
into a TorchRL :class:`~torchrl.record.loggers.Logger` (``CSVLogger``, ``TensorboardLogger``,
``WandbLogger`` in offline mode) for one training stage; the trainers
(:class:`torchrl_dr.trainers.OfflineTrainer`, :func:`torchrl_dr.trainers.train_sac`) take any such
logger as their ``logger`` argument. :func:`library_logs_to_stderr` keeps library INFO lines (TorchRL
writes its own to stdout) off the stdout of tools whose stdout is one JSON object.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger, WandbLogger

__all__ = ["LOGGER_BACKENDS", "make_logger", "library_logs_to_stderr", "trim_csv_scalars", "rewind_logger",
           "restart_logs_without_checkpoint"]

#: the ``logger.backend`` values.
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "none")


def make_logger(logger_cfg: Mapping[str, Any] | None, exp_name: str, csv_dir: str | Path,
                run_dir: str | Path) -> Logger | None:
    """The TorchRL logger of one training stage.

    Args:
        logger_cfg: the ``logger`` config (``backend``, ``log_dir``, ``project``, ``offline``);
            None means ``csv``.
        exp_name: the experiment name (the stage, e.g. ``offline_mvr_rfqi``).
        csv_dir: where a ``csv`` logger writes (``<csv_dir>/train/scalars/*.csv``: inside the
            stage's artefact, so the logs travel with it).
        run_dir: the run directory; TensorBoard / W&B runs go to ``<run_dir>/logs`` unless
            ``log_dir`` is set.

    Returns:
        ``CSVLogger``, ``TensorboardLogger``, ``WandbLogger`` or None (``backend: none``).

    Raises:
        ValueError: an unknown backend.
        ImportError: the backend's package (tensorboard, wandb) is not installed, naming it.
    """
    cfg = dict(logger_cfg or {})
    backend = cfg.get("backend", "csv")
    if backend not in LOGGER_BACKENDS:
        raise ValueError(f"logger.backend={backend!r} is not valid; expected one of {list(LOGGER_BACKENDS)}")
    if backend == "none":
        return None
    if backend == "csv":
        return CSVLogger(exp_name="train", log_dir=str(csv_dir))
    log_dir = Path(cfg.get("log_dir") or Path(run_dir) / "logs")
    log_dir.mkdir(parents=True, exist_ok=True)
    if backend == "tensorboard":
        try:
            import tensorboard  # noqa: F401
        except ImportError as err:
            raise ImportError("logger=tensorboard needs the tensorboard package "
                              "(pip install 'torchrl_dr[test]' or pip install tensorboard)") from err
        return TensorboardLogger(exp_name=exp_name, log_dir=str(log_dir))
    try:
        import wandb  # noqa: F401
    except ImportError as err:
        raise ImportError("logger=wandb needs the wandb package (pip install 'torchrl_dr[wandb]')") from err
    return WandbLogger(exp_name=exp_name, offline=bool(cfg.get("offline", True)), save_dir=str(log_dir),
                       project=str(cfg.get("project", "torchrl_dr")), log_env_packages=False)


def library_logs_to_stderr() -> None:
    """Points the console handlers of the ``torchrl`` logger (stdout by default) at stderr.

    Call it first in a tool whose stdout is one JSON object (the benchmarks); the same as
    starting it with ``TORCHRL_CONSOLE_STREAM=stderr``.
    """
    import torchrl  # noqa: F401  (installs its handler)

    for handler in logging.getLogger("torchrl").handlers:
        if isinstance(handler, logging.StreamHandler) and handler.stream in (sys.stdout, sys.__stdout__):
            handler.setStream(sys.stderr)


def trim_csv_scalars(log_dir: str | Path, max_step: int) -> int:
    """Drops the rows past ``max_step`` from every CSV scalar file under ``log_dir``.

    A run resumed from its checkpoint at step ``max_step`` logs the steps after it again. The rows
    a killed attempt wrote after that checkpoint would otherwise stand twice in TorchRL's
    ``CSVLogger`` files, which it appends to. So trim them before resuming, and the files then
    end as an uninterrupted run's do.

    Args:
        log_dir: a ``csv`` logger's directory (``<log_dir>/<exp>/scalars/<name>.csv``, rows
            ``step,value``).
        max_step: the checkpoint's step; rows with a larger step are dropped.

    Returns:
        The rows dropped.

    Raises:
        ValueError: a row whose step is not a number, naming the file and the line.
    """
    dropped = 0
    for path in sorted(Path(log_dir).glob("**/scalars/*.csv")):
        lines = path.read_text().splitlines(keepends=True)
        kept = []
        for number, line in enumerate(lines, 1):
            if not line.strip():  # a blank line holds no row
                kept.append(line)
                continue
            head = line.split(",", 1)[0]
            try:
                step = float(head)
            except ValueError:
                raise ValueError(f"{path}:{number}: step {head!r} is not a number; expected 'step,value' rows "
                                 "of TorchRL's CSVLogger") from None
            if step <= max_step:
                kept.append(line)
        if len(kept) != len(lines):
            dropped += len(lines) - len(kept)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text("".join(kept))
            os.replace(tmp, path)
    return dropped


def rewind_logger(logger: Logger | None, step: int) -> int:
    """Rewinds a trainer's logger to the checkpoint it resumes from, at ``step``.

    A ``CSVLogger``'s files lose their rows past ``step`` (:func:`trim_csv_scalars`), and the
    logger reopens them for appending. Other backends cannot rewrite what they logged: they keep
    the rows logged after the checkpoint, and the resumed run logs those steps again.

    Args:
        logger: the trainer's logger (None: nothing to do).
        step: the step (environment steps, or updates) of the checkpoint.

    Returns:
        The CSV rows dropped.
    """
    if not isinstance(logger, CSVLogger):
        return 0
    dropped = trim_csv_scalars(logger.experiment.log_dir, step)
    for fd in logger.experiment.files.values():  # reopened in append mode at the next row
        fd.close()
    logger.experiment.files.clear()
    return dropped


def restart_logs_without_checkpoint(log_dir: str | Path | None, checkpoint: str | Path,
                                    logger: Logger | None = None) -> int:
    """Empties a stage's CSV logs when it has no checkpoint to resume from.

    A stage killed before its first checkpoint starts over from step 0, so the rows its killed
    attempt wrote must go too; a stage with a checkpoint keeps them, and its trainer rewinds them
    to that checkpoint (:func:`rewind_logger`).

    Args:
        log_dir: the CSV logs' directory (None, or one not there yet: nothing to empty).
        checkpoint: the stage's checkpoint file.
        logger: a logger already open on those files, rewound too (None: none open).

    Returns:
        The CSV rows dropped (0 when ``checkpoint`` exists).
    """
    if Path(checkpoint).is_file():
        return 0
    dropped = rewind_logger(logger, -1)
    if log_dir is not None and Path(log_dir).is_dir():
        dropped += trim_csv_scalars(log_dir, -1)
    return dropped
