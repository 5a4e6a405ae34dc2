"""Networks, policies and exploration: BCQ's and SAC's networks, CEM MPC, epsilon-greedy, stacked networks."""

from torchrl_dr.modules.stacked import StackedLinear, StackedMLP, linears_of, stack_linears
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
from torchrl_dr.modules.device import OnDevice, on_device
from torchrl_dr.modules.exploration import EpsilonGreedy
from torchrl_dr.modules.mpc import MPCPolicy
from torchrl_dr.modules.sac import FeatureMLP, make_sac_actor, make_sac_qvalue

__all__ = [
    "ActionVAE",
    "BCQPolicy",
    "BoxNormalizer",
    "DualNetwork",
    "PerturbationActor",
    "StateFeatures",
    "TwinCritic",
    "mlp",
    "FeatureMLP",
    "make_sac_actor",
    "make_sac_qvalue",
    "MPCPolicy",
    "EpsilonGreedy",
    "OnDevice",
    "on_device",
    "StackedLinear",
    "StackedMLP",
    "linears_of",
    "stack_linears",
]
