"""Offline data: the transition keys, dataset generation (memory-mapped) and loading."""

from torchrl_dr.data.dataset import generate_dataset, load_dataset
from torchrl_dr.data.keys import HISTORY_KEYS, K_SAMPLE_KEYS, TRANSITION_KEYS

__all__ = ["TRANSITION_KEYS", "K_SAMPLE_KEYS", "HISTORY_KEYS", "generate_dataset", "load_dataset"]
