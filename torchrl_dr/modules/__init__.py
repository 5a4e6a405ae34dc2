"""Networks, policies and exploration: BCQ's networks, stacked networks of S independent runs."""

from torchrl_dr.modules.batched import BatchedLinear, BatchedMLP, linears_of, stack_linears
from torchrl_dr.modules.bcq import (
    ActionVAE,
    BCQPolicy,
    BoxNormalizer,
    DualNetwork,
    PerturbationActor,
    StateFeatures,
    TwinCritic,
    mlp,
)

__all__ = [
    "ActionVAE",
    "BCQPolicy",
    "BoxNormalizer",
    "DualNetwork",
    "PerturbationActor",
    "StateFeatures",
    "TwinCritic",
    "mlp",
    "BatchedLinear",
    "BatchedMLP",
    "linears_of",
    "stack_linears",
]
