"""SAC's networks, as TorchRL's SAC example builds them: a tanh-Gaussian actor and a Q-critic.

Glossary (code name -> SAC symbol): ``make_sac_actor`` -> pi_phi(a | s) (tanh-squashed Gaussian
on the action box), ``make_sac_qvalue`` -> Q_theta(s, a) (``SACLoss`` stacks two of them for
the clipped double-Q target). The training loop is :func:`torchrl_dr.trainers.sac.train_sac`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator

from torchrl_dr.modules.bcq import BoxNormalizer, StateFeatures

__all__ = ["FeatureMLP", "make_sac_actor", "make_sac_qvalue"]


class FeatureMLP(nn.Module):
    """An MLP on (phi(s), extra inputs): the box-normalised state with each angle as (cos, sin).

    Args:
        state_low, state_high: the state box [ds] (non-angle coordinates are mapped to [-1, 1]).
        angle_dims: indices of the angle coordinates (``sim.angle_dims``).
        extra_dim: width of the extra inputs concatenated after phi(s) (the action, for a critic).
        out_features: output width.
        hidden: hidden layer widths.
    """

    def __init__(self, state_low: torch.Tensor, state_high: torch.Tensor, angle_dims: Sequence[int],
                 extra_dim: int, out_features: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.box = BoxNormalizer(torch.as_tensor(state_low), torch.as_tensor(state_high))
        self._features = StateFeatures(self.box, angle_dims, self.box.dim)
        self.mlp = MLP(in_features=self._features.dim + int(extra_dim), out_features=int(out_features),
                       num_cells=[int(h) for h in hidden], activation_class=nn.ReLU)

    def forward(self, observation: torch.Tensor, *extra: torch.Tensor) -> torch.Tensor:
        x = self._features(observation)
        return self.mlp(torch.cat([x, *extra], -1) if extra else x)


def make_sac_actor(obs_dim: int, action_low: torch.Tensor, action_high: torch.Tensor,
                   hidden: Sequence[int] = (256, 256),
                   state_box: tuple[torch.Tensor, torch.Tensor] | None = None,
                   angle_dims: Sequence[int] = ()) -> ProbabilisticActor:
    """SAC's tanh-Gaussian actor pi(a | s) on the action box, as TorchRL's SAC example builds it.

    Args:
        obs_dim: state dimension d_s.
        action_low, action_high: the action box [d_a] (the tanh is rescaled to it).
        hidden: hidden layer widths.
        state_box: optional (low, high) of the state box: the network then sees the features of
            :class:`FeatureMLP` (normalised state, angles as (cos, sin)) instead of the raw state.
        angle_dims: the angle coordinates (with ``state_box``).

    Returns:
        A ``ProbabilisticActor`` reading ``observation`` and writing ``action`` (the mode under
        ``ExplorationType.DETERMINISTIC``, a sample under ``RANDOM``).
    """
    action_dim = int(action_low.numel())
    body = (MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=list(hidden), activation_class=nn.ReLU)
            if state_box is None else FeatureMLP(*state_box, angle_dims, 0, 2 * action_dim, hidden))
    net = nn.Sequential(body, NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4))
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module=module,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_low.float(), "high": action_high.float(), "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )


def make_sac_qvalue(obs_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256),
                    state_box: tuple[torch.Tensor, torch.Tensor] | None = None,
                    angle_dims: Sequence[int] = ()) -> ValueOperator:
    """SAC's critic Q(s, a): an MLP on [observation, action] writing ``state_action_value``.

    With ``state_box`` it sees [phi(s), action] (:class:`FeatureMLP`) instead of the raw state.
    """
    net = (MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)
           if state_box is None else FeatureMLP(*state_box, angle_dims, action_dim, 1, hidden))
    return ValueOperator(module=net, in_keys=["observation", "action"])
