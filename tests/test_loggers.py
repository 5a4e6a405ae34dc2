"""The ``logger`` config group: TorchRL loggers built from it reach the trainers."""

from __future__ import annotations

import importlib.util
import logging
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule
from torchrl.record.loggers import CSVLogger, TensorboardLogger

from torchrl_dr.loggers import library_logs_to_stderr, make_logger
from torchrl_dr.trainers import OfflineTrainer, memmap_replay_buffer

HAS_TB = importlib.util.find_spec("tensorboard") is not None


class _Regression(LossModule):
    """Least squares of ``target`` on ``observation``: the smallest loss a trainer can run."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Linear(3, 1)

    def forward(self, td: TensorDictBase) -> TensorDict:
        err = self.net(td["observation"]) - td["target"]
        return TensorDict({"loss_mse": err.pow(2).mean()}, [])


def _buffer(tmp_path: Path):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(256, 3, generator=g)
    data = TensorDict({"observation": x, "target": x.sum(-1, keepdim=True)}, [256])
    return memmap_replay_buffer(tmp_path / "storage", max_size=256, data=data)


def test_make_logger_backends(tmp_path):
    csv = make_logger({"backend": "csv"}, "offline_fqi", tmp_path / "art" / "logs", tmp_path)
    assert isinstance(csv, CSVLogger)
    assert make_logger({"backend": "none"}, "x", tmp_path, tmp_path) is None
    with pytest.raises(ValueError, match="logger.backend='mlflow'.*csv"):
        make_logger({"backend": "mlflow"}, "x", tmp_path, tmp_path)
    if importlib.util.find_spec("wandb") is None:
        with pytest.raises(ImportError, match="wandb package"):
            make_logger({"backend": "wandb"}, "x", tmp_path, tmp_path)


@pytest.mark.skipif(not HAS_TB, reason="tensorboard is not installed (it is in the test extra)")
def test_trainer_writes_tensorboard_events(tmp_path):
    logger = make_logger({"backend": "tensorboard", "log_dir": str(tmp_path / "tb")}, "offline_x", tmp_path, tmp_path)
    assert isinstance(logger, TensorboardLogger)
    trainer = OfflineTrainer(_Regression(), _buffer(tmp_path), total_updates=20, batch_size=32, tau=None,
                             logger=logger, log_every=5, progress_bar=False)
    trainer.train()
    events = list((tmp_path / "tb" / "offline_x").rglob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events[0].parent))
    acc.Reload()
    assert [e.step for e in acc.Scalars("loss_mse")] == [5, 10, 15, 20]


def test_trainer_rejects_a_non_logger(tmp_path):
    with pytest.raises(ValueError, match="torchrl Logger"):
        OfflineTrainer(_Regression(), _buffer(tmp_path), total_updates=1, tau=None, logger=print)


def test_library_info_lines_go_to_stderr(capfd):
    handlers = [h for h in logging.getLogger("torchrl").handlers if isinstance(h, logging.StreamHandler)]
    assert handlers  # torchrl installs its console handler on import
    streams = [h.stream for h in handlers]
    try:
        for h in handlers:  # torchrl's default: the console handler writes to stdout
            h.setStream(sys.stdout)
        library_logs_to_stderr()
        logging.getLogger("torchrl").info("library line")
        print("{}")
        out = capfd.readouterr()
        assert out.out.strip() == "{}"
        assert "library line" in out.err
    finally:
        for h, s in zip(handlers, streams):
            h.setStream(s)


def test_trim_csv_scalars_drops_the_rows_past_a_step_and_names_a_foreign_row(tmp_path):
    from torchrl_dr.loggers import trim_csv_scalars

    scalars = tmp_path / "train" / "scalars"
    scalars.mkdir(parents=True)
    (scalars / "a.csv").write_text("50,1.0\n100,2.0\n150,3.0\n")
    (scalars / "b.csv").write_text("100,5.0\n")
    assert trim_csv_scalars(tmp_path, 100) == 1
    assert (scalars / "a.csv").read_text() == "50,1.0\n100,2.0\n"
    assert (scalars / "b.csv").read_text() == "100,5.0\n"
    assert trim_csv_scalars(tmp_path, -1) == 3  # no checkpoint: the run starts over, so do its logs
    (scalars / "c.csv").write_text("step,value\n")
    with pytest.raises(ValueError, match=r"c.csv:1: step 'step' is not a number"):
        trim_csv_scalars(tmp_path, 10)


def test_restart_logs_without_checkpoint_empties_only_a_run_that_starts_over(tmp_path):
    from torchrl.record.loggers import CSVLogger

    from torchrl_dr.loggers import restart_logs_without_checkpoint

    logs, checkpoint = tmp_path / "logs", tmp_path / "checkpoint.pt"
    logger = CSVLogger(exp_name="train", log_dir=str(logs))
    logger.log_scalar("loss", 1.0, step=10)
    logger.log_scalar("loss", 2.0, step=20)
    rows = logs / "train" / "scalars" / "loss.csv"
    checkpoint.write_bytes(b"x")
    assert restart_logs_without_checkpoint(logs, checkpoint, logger) == 0  # resumed: the trainer rewinds
    assert len(rows.read_text().splitlines()) == 2
    checkpoint.unlink()
    assert restart_logs_without_checkpoint(logs, checkpoint, logger) == 2
    logger.log_scalar("loss", 3.0, step=10)  # the open logger appends to the emptied file
    assert rows.read_text().splitlines() == ["10,3.0"]
    assert restart_logs_without_checkpoint(tmp_path / "none", checkpoint) == 0  # no logs yet
