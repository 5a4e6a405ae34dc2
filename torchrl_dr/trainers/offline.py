"""Offline training loop: replay buffer on disk -> loss -> optimiser -> target update -> logs.

One job: run gradient updates of a TorchRL ``LossModule`` (e.g. :class:`~torchrl_dr.objectives.FQILoss`,
:class:`~torchrl_dr.objectives.RFQILoss`) on minibatches drawn from a replay buffer (typically a
``LazyMemmapStorage`` of 10^6 transitions on disk), with target-network updates outside the loss
(TorchRL ``SoftUpdate``: Polyak tau, or ``HardUpdate``: a copy every M updates), a tqdm progress bar, TorchRL ``CSVLogger`` logs and resumable checkpoints.
Library code: no hydra; the pipeline passes plain keyword arguments.

Determinism: minibatch indices come from the trainer's own ``torch.Generator`` (seeded by ``seed``,
installed in the buffer with ``set_rng``); the loss has its own generator. A run resumed from a
checkpoint continues with exactly the numbers of an uninterrupted run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import ReplayBuffer
from torchrl.objectives import HardUpdate, LossModule, SoftUpdate
from torchrl.record.loggers import Logger
from torchrl.record.loggers.csv import CSVLogger
from tqdm.auto import tqdm

from torchrl_dr.checkpointing import check_int_args, load_checkpoint_dict, save_atomic, tensors_to
from torchrl_dr.loggers import rewind_logger

__all__ = ["OfflineTrainer", "memmap_replay_buffer", "make_adam", "TARGET_UPDATES"]

#: target-network schedules: Polyak averaging every update, or a hard copy every M updates.
TARGET_UPDATES = ("soft", "hard")

CHECKPOINT_NAME = "checkpoint.pt"
_STATE_KEYS = ("updates", "loss", "optimizer", "target_updater", "generator", "last_metrics")


def make_adam(params: Iterable[nn.Parameter], lr: float = 1e-3, impl: str = "fused") -> torch.optim.Adam:
    """Adam over ``params``.

    Args:
        params: parameters to optimise.
        lr: learning rate.
        impl: ``"fused"`` (default: fastest on CPU in benchmarks/bench_rfqi.py), ``"foreach"`` or
            ``"single"`` (the per-tensor loop).

    Returns:
        The optimiser.
    """
    if impl not in ("fused", "foreach", "single"):
        raise ValueError(f"impl must be 'fused', 'foreach' or 'single', got {impl!r}")
    if impl == "fused":
        return torch.optim.Adam(params, lr=lr, fused=True)
    return torch.optim.Adam(params, lr=lr, foreach=impl == "foreach")


def memmap_replay_buffer(
    scratch_dir: str | Path,
    max_size: int = 1_000_000,
    data: TensorDictBase | None = None,
    batch_size: int | None = None,
) -> TensorDictReplayBuffer:
    """A ``TensorDictReplayBuffer`` over a ``LazyMemmapStorage`` whose files live in ``scratch_dir``.

    Args:
        scratch_dir: directory of the memory-mapped files (kept after exit).
        max_size: capacity in transitions (10^6 for the paper's datasets).
        data: optional transitions (batch [N]) written into the buffer.
        batch_size: default sample size.

    Returns:
        The replay buffer (its storage files are kept in ``scratch_dir`` after exit).

    Raises:
        ValueError: ``max_size < 1``, a non-flat ``data`` batch, or more data than ``max_size``.
    """
    if max_size < 1:
        raise ValueError(f"max_size must be >= 1, got {max_size}")
    rb = TensorDictReplayBuffer(
        storage=LazyMemmapStorage(max_size, scratch_dir=str(scratch_dir)), batch_size=batch_size
    )
    if data is not None:
        if data.batch_dims != 1:
            raise ValueError(f"data must have a flat batch [N], got batch_size {tuple(data.batch_size)}")
        if data.shape[0] > max_size:
            raise ValueError(f"data has {data.shape[0]} transitions, more than max_size={max_size}")
        rb.extend(data)
    return rb


class OfflineTrainer:
    """Gradient updates of a loss on minibatches of an offline replay buffer.

    Each update: sample ``batch_size`` transitions, evaluate the loss, sum every ``loss_*`` entry,
    one optimiser step over all loss parameters (the FQI / RFQI losses keep their terms separated,
    so the sum is equivalent to one step per network), then the target-network update: a
    ``SoftUpdate`` (theta' <- (1 - tau) theta' + tau theta, about N tau backups in N updates) or a
    ``HardUpdate`` (theta' <- theta every M updates: N / M backups, each fitted for M updates).

    Args:
        loss_module: a TorchRL ``LossModule`` returning ``loss_*`` keys.
        replay_buffer: a TorchRL replay buffer (e.g. :func:`memmap_replay_buffer`), not empty.

    Keyword Args:
        total_updates: number of gradient updates of the whole run (a resumed run stops there too).
        batch_size: minibatch size.
        lr: learning rate of the default Adam optimiser.
        tau: Polyak coefficient of the target networks (theta' <- (1 - tau) theta' + tau theta) of
            ``target_update="soft"``; ``None`` for a loss without target networks.
        target_update: ``"soft"`` (Polyak ``tau``, TorchRL ``SoftUpdate``) or ``"hard"`` (copy every
            ``target_update_period`` updates, TorchRL ``HardUpdate``).
        target_update_period: M, updates between hard copies (``target_update="hard"``).
        optimizer: optional factory ``params -> torch.optim.Optimizer`` replacing Adam.
        adam_impl: ``"fused"``, ``"foreach"`` or ``"single"`` for the default Adam.
        logger: any TorchRL ``Logger`` (``CSVLogger``, ``TensorboardLogger``, ``WandbLogger``, see
            :func:`torchrl_dr.loggers.make_logger`) receiving the scalars; overrides ``log_dir``.
        log_dir: directory of the default CSV logs (``<log_dir>/<exp_name>/scalars/*.csv``) when no
            ``logger`` is given; ``None`` (and no ``logger``): no logs.
        exp_name: name of the default CSV experiment.
        log_every: updates between log rows (0: never).
        checkpoint_dir: directory of ``checkpoint.pt``; ``None``: no checkpoints.
        checkpoint_every: updates between checkpoints (0: only at the end of :meth:`train`).
        resume: load ``checkpoint_dir/checkpoint.pt`` if it exists when :meth:`train` starts.
        progress_bar: show a tqdm progress bar.
        seed: seed of the minibatch sampler's generator.
        device: device of the loss module (the trainer moves it there) and of its minibatches
            (sampled from the replay buffer where it lives, then copied); ``None``: neither is
            moved (the CPU default, every earlier result unchanged).
    """

    def __init__(
        self,
        loss_module: LossModule,
        replay_buffer: ReplayBuffer,
        *,
        total_updates: int,
        batch_size: int = 100,
        lr: float = 1e-3,
        tau: float | None = 0.005,
        target_update: str = "soft",
        target_update_period: int = 200,
        optimizer: Callable[[Iterable[nn.Parameter]], torch.optim.Optimizer] | None = None,
        adam_impl: str = "fused",
        logger: Logger | None = None,
        log_dir: str | Path | None = None,
        exp_name: str = "offline",
        log_every: int = 100,
        checkpoint_dir: str | Path | None = None,
        checkpoint_every: int = 0,
        resume: bool = True,
        progress_bar: bool = True,
        seed: int = 0,
        device: str | torch.device | None = None,
    ) -> None:
        if not isinstance(loss_module, LossModule):
            raise ValueError(f"loss_module must be a torchrl LossModule, got {type(loss_module).__name__}")
        check_int_args((("total_updates", total_updates, 0), ("batch_size", batch_size, 1), ("log_every", log_every, 0),
                        ("checkpoint_every", checkpoint_every, 0)))
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        if target_update not in TARGET_UPDATES:
            raise ValueError(f"target_update must be one of {TARGET_UPDATES}, got {target_update!r}")
        if target_update == "soft" and tau is not None and not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must lie in (0, 1], got {tau}")
        if target_update == "hard" and (isinstance(target_update_period, bool) or int(target_update_period) != target_update_period
                                        or target_update_period < 1):
            raise ValueError(f"target_update_period must be an int >= 1, got {target_update_period!r}")
        if checkpoint_every and checkpoint_dir is None:
            raise ValueError("checkpoint_every > 0 needs a checkpoint_dir")
        if len(replay_buffer) == 0:
            raise ValueError("replay_buffer is empty: nothing to train on")
        if logger is not None and not isinstance(logger, Logger):
            raise ValueError(f"logger must be a torchrl Logger, got {type(logger).__name__}")
        self.device = torch.device(device) if device is not None else None
        if self.device is not None:
            loss_module.to(self.device)
        self.loss_module = loss_module
        self.replay_buffer = replay_buffer
        self.total_updates = total_updates
        self.batch_size = batch_size
        self.log_every = log_every
        self.checkpoint_every = checkpoint_every
        self.checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
        self.resume = resume
        self.progress_bar = progress_bar
        self.generator = torch.Generator().manual_seed(int(seed))
        replay_buffer.set_rng(self.generator)
        params = list(loss_module.parameters())
        self.optimizer = optimizer(params) if optimizer is not None else make_adam(params, lr, adam_impl)
        if target_update == "hard":
            self.target_updater = HardUpdate(loss_module, value_network_update_interval=int(target_update_period))
        else:
            self.target_updater = SoftUpdate(loss_module, tau=tau) if tau is not None else None
        if logger is None and log_dir is not None:
            logger = CSVLogger(exp_name=exp_name, log_dir=str(log_dir))
        self.logger = logger
        self.updates = 0
        self.last_metrics: dict[str, float] = {}

    # ------------------------------------------------------------------ one update
    def step(self) -> TensorDictBase:
        """One gradient update on a fresh minibatch; returns the loss outputs (detached)."""
        batch = self.replay_buffer.sample(self.batch_size)
        if self.device is not None:
            batch = batch.to(self.device)
        out = self.loss_module(batch)
        losses = [value for key, value in out.items() if key.startswith("loss_")]
        if not losses:
            raise ValueError(f"{type(self.loss_module).__name__} returned no 'loss_*' entries: {list(out.keys())}")
        total = torch.stack(losses).sum()
        if not torch.isfinite(total):
            raise FloatingPointError(f"non-finite loss at update {self.updates}: {dict(out.items())}")
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if self.target_updater is not None:
            self.target_updater.step()
        self.updates += 1
        return out.detach()

    # ------------------------------------------------------------------ loop
    def train(self) -> dict[str, float]:
        """Run until ``total_updates`` (resuming from a checkpoint if asked); returns the last metrics."""
        if self.resume and self.checkpoint_path is not None and self.checkpoint_path.exists():
            self.load_checkpoint(self.checkpoint_path)
        bar = tqdm(
            total=self.total_updates, initial=self.updates, disable=not self.progress_bar, desc="offline updates"
        )
        t_last, n_last = time.perf_counter(), self.updates
        try:
            while self.updates < self.total_updates:
                out = self.step()
                bar.update(1)
                if self.log_every and self.updates % self.log_every == 0:
                    now = time.perf_counter()
                    metrics = {key: float(value) for key, value in out.items() if value.numel() == 1}
                    metrics["updates_per_second"] = (self.updates - n_last) / max(now - t_last, 1e-12)
                    t_last, n_last = now, self.updates
                    self._log(metrics)
                    bar.set_postfix({k: f"{v:.3g}" for k, v in metrics.items() if k.startswith("loss_")})
                if self.checkpoint_every and self.updates % self.checkpoint_every == 0:
                    self.save_checkpoint()
        finally:
            bar.close()
            if self.logger is not None:
                self.logger.flush()
        if self.checkpoint_path is not None:
            self.save_checkpoint()
        return self.last_metrics

    def _log(self, metrics: dict[str, float]) -> None:
        self.last_metrics = metrics
        if self.logger is not None:
            for key, value in metrics.items():
                self.logger.log_scalar(key, value, step=self.updates)

    # ------------------------------------------------------------------ checkpoints
    @property
    def checkpoint_path(self) -> Path | None:
        """``checkpoint_dir / checkpoint.pt`` (None without a ``checkpoint_dir``)."""
        return self.checkpoint_dir / CHECKPOINT_NAME if self.checkpoint_dir is not None else None

    def state_dict(self) -> dict:
        """Everything a resumed run needs: update count, loss/optimizer/target state, generator, metrics."""
        return {
            "updates": self.updates,
            "loss": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "target_updater": self.target_updater.state_dict() if self.target_updater is not None else None,
            "generator": self.generator.get_state(),
            "last_metrics": dict(self.last_metrics),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores a :meth:`state_dict` (use :meth:`load_checkpoint` for a file).

        Raises:
            ValueError: ``state`` lacks one of the entries :meth:`state_dict` writes.
        """
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ValueError(f"trainer state lacks the entries {missing}; it holds {sorted(state)}")
        self.loss_module.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.target_updater is not None and state["target_updater"] is not None:
            self.target_updater.load_state_dict(state["target_updater"])
        self.generator.set_state(state["generator"])
        self.updates = int(state["updates"])
        self.last_metrics = dict(state["last_metrics"])

    def save_checkpoint(self, path: str | Path | None = None) -> Path:
        """Write the trainer state atomically (temp file + rename); returns the path.

        The file is device-free: a trainer on another device writes CPU copies (on the CPU the
        state is written as it is), and :meth:`load_checkpoint` copies them back where the loss
        and the optimiser live.
        """
        path = Path(path) if path is not None else self.checkpoint_path
        if path is None:
            raise ValueError("no checkpoint path: pass one or set checkpoint_dir")
        return save_atomic(tensors_to(self.state_dict(), "cpu"), path)

    def load_checkpoint(self, path: str | Path) -> None:
        """Restore the trainer state and drop CSV rows logged after the checkpoint's update.

        Args:
            path: a file written by :meth:`save_checkpoint`.

        Raises:
            ValueError: the file is missing, truncated/corrupt, or not a trainer checkpoint.
        """
        state = load_checkpoint_dict(path, _STATE_KEYS, "trainer checkpoint")
        self.load_state_dict(state)
        rewind_logger(self.logger, self.updates)
