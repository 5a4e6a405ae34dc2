"""The GP as the ``dynamics`` of TorchRL's general :class:`torchrl.modules.WorldModel`.

TorchRL 0.15's ``WorldModel(encoder, dynamics, reward_head)`` is a TensorDict module that encodes
the observation, advances it and predicts the reward. The paper's learned model P_f̂ has no latent
space and a *known* reward, so :func:`gp_world_model` composes

* an identity encoder (the latent is the observation s itself),
* :class:`~torchrl_dr.models.GPDynamicsModel` as the dynamics ((s, a) -> ("next", "observation")
  = μ_n(s, a), and ("next", "observation_std") = σ_n(s, a)),
* :class:`KnownReward`, the simulator's r(s, a, s') as the reward head (-> ("next", "reward")).

Any such world model (or any TensorDict module writing ("next", "observation")) drives
:class:`torchrl_dr.envs.GPModelEnv`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import WorldModel

from torchrl_dr.models.gp import GPDynamicsModel

if TYPE_CHECKING:
    from torchrl_dr.envs.simulator import Simulator

__all__ = ["KnownReward", "identity_encoder", "gp_world_model"]


class KnownReward(TensorDictModuleBase):
    """Reward head that evaluates a simulator's known reward r(s, a, s').

    Reads ``observation`` [..., ds], ``action`` [..., da] and ``("next", "observation")``; writes
    ``("next", "reward")`` [..., 1] in the simulator's dtype. The simulator is never queried (its
    counter stays 0).

    Args:
        simulator: the simulator whose ``reward`` is used.
    """

    in_keys = ["observation", "action", ("next", "observation")]
    out_keys = [("next", "reward")]

    def __init__(self, simulator: Simulator) -> None:
        super().__init__()
        if not callable(getattr(simulator, "reward", None)):
            raise ValueError(f"simulator must have a reward(s, a, s') method, got {type(simulator).__name__}")
        self.simulator = simulator

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        dtype = self.simulator.dtype
        s = tensordict.get("observation").to(dtype)
        a = tensordict.get("action").to(dtype)
        s_next = tensordict.get(("next", "observation")).to(dtype)
        tensordict.set(("next", "reward"), self.simulator.reward(s, a, s_next).unsqueeze(-1))
        return tensordict


def identity_encoder(key: str = "observation") -> TensorDictModule:
    """The encoder of a world model whose latent is the observation itself (``key`` -> ``key``)."""
    return TensorDictModule(nn.Identity(), in_keys=[key], out_keys=[key])


def gp_world_model(model: GPDynamicsModel, simulator: Simulator) -> WorldModel:
    """``torchrl.modules.WorldModel(identity encoder, GP dynamics, known reward)``.

    Args:
        model: the GP world model f̂_n (its ``in_keys`` must be ``observation`` / ``action`` and its
            first out key ``("next", "observation")``).
        simulator: supplies the known reward r(s, a, s') (never queried).

    Returns:
        The composed ``WorldModel``: ``world_model(td)`` writes ``("next", "observation")``,
        ``("next", "observation_std")`` (if ``model.compute_std``) and ``("next", "reward")``.

    Raises:
        ValueError: ``model`` is not a :class:`GPDynamicsModel` with the default keys.
    """
    if not isinstance(model, GPDynamicsModel):
        raise ValueError(f"model must be a GPDynamicsModel, got {type(model).__name__}")
    if list(model.in_keys) != ["observation", "action"] or model.out_keys[0] != ("next", "observation"):
        raise ValueError(f"gp_world_model needs in_keys ['observation', 'action'] and out key ('next', 'observation'), "
                         f"got {model.in_keys} -> {model.out_keys}")
    return WorldModel(identity_encoder(), model, KnownReward(simulator))
