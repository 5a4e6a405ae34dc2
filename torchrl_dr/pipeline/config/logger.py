"""Schema of the ``logger`` group (where the trainers' scalars go) and its checks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torchrl_dr.pipeline.config.checks import choice

__all__ = ["LoggerConfig", "check_logger_installed", "validate_logger"]


@dataclass
class LoggerConfig:
    """Where the trainers' scalars go (TorchRL ``torchrl.record.loggers``).

    Attributes:
        backend: ``csv`` (``CSVLogger``, the default: one CSV per scalar in each training stage's
            artefact, ``logs/train/scalars/``), ``tensorboard`` (``TensorboardLogger``, event
            files under ``log_dir``), ``wandb`` (``WandbLogger`` in offline mode unless
            ``offline`` is false; needs the ``wandb`` package) or ``none``.
        log_dir: directory of the TensorBoard / W&B runs ("" = ``<run_dir>/logs``); each training
            stage logs to its own experiment ``<stage>`` there. Ignored by ``csv``.
        project: W&B project name.
        offline: W&B offline mode (no network; ``wandb sync`` uploads later).
    """

    backend: str = "csv"
    log_dir: str = ""
    project: str = "torchrl_dr"
    offline: bool = True


def check_logger_installed(backend: str) -> None:
    """The logger backend's package is importable (checked before any work, not at the first log)."""
    import importlib.util

    package = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(backend)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ValueError(f"logger.backend={backend!r} needs the {package} package, which is not installed "
                         f"(pip install {package}); expected an installed backend or logger=csv")


def validate_logger(cfg: Any) -> None:
    """``logger.backend`` is one of :data:`torchrl_dr.loggers.LOGGER_BACKENDS` and its package is installed."""
    if "logger" in cfg:
        choice("logger.backend", cfg.logger.backend)
        check_logger_installed(cfg.logger.backend)
