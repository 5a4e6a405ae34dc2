"""Robust objectives: the worst-case expectation operator and FQI / RFQI losses.

The networks the losses train (BCQ's VAE, perturbation actor, twin critic, dual network, policy)
live in :mod:`torchrl_dr.modules`.
"""

from torchrl_dr.objectives.fqi import FQILoss
from torchrl_dr.objectives.functional import worst_case_expectation
from torchrl_dr.objectives.rfqi import RFQILoss

__all__ = [
    "worst_case_expectation",
    "FQILoss",
    "RFQILoss",
]
