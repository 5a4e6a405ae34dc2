"""World models: the multi-output GP dynamics model f̂_n = μ_n, its hyperparameters and its
composition as a TorchRL ``WorldModel``."""

from torchrl_dr.models.gp import GPDynamicsModel, wrap_angle
from torchrl_dr.models.hyperparams import HYPERPARAMS
from torchrl_dr.models.world_model import KnownReward, gp_world_model, identity_encoder

__all__ = ["GPDynamicsModel", "HYPERPARAMS", "wrap_angle", "KnownReward", "gp_world_model", "identity_encoder"]
