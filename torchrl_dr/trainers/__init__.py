"""Training loops."""

from torchrl_dr.trainers.offline import OfflineTrainer, make_adam, memmap_replay_buffer
from torchrl_dr.trainers.offline_stacked import StackedOfflineTrainer
from torchrl_dr.trainers.sac import train_sac
from torchrl_dr.trainers.sac_stacked import train_sac_stacked
from torchrl_dr.trainers.sac_stacked_update import StackedSAC

__all__ = ["OfflineTrainer", "memmap_replay_buffer", "make_adam", "StackedOfflineTrainer", "StackedSAC", "train_sac",
           "train_sac_stacked"]
