"""World models: the multi-output GP dynamics model f̂_n = μ_n (``gp.py``), its linear algebra
(``linalg.py``), the box / delta / angle transition layer and TensorDict face (``transition.py``),
its hyperparameters and its composition as a TorchRL ``WorldModel``."""

from torchrl_dr.models.gp import GPDynamicsModel
from torchrl_dr.gp_hyperparams import HYPERPARAMS
from torchrl_dr.models.transition import DeltaTransitionModel
from torchrl_dr.models.world_model import KnownReward, gp_world_model, identity_encoder

__all__ = ["GPDynamicsModel", "DeltaTransitionModel", "HYPERPARAMS", "KnownReward", "gp_world_model", "identity_encoder"]
