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

__all__ = ["make_sac_actor", "make_sac_qvalue"]


def make_sac_actor(obs_dim: int, action_low: torch.Tensor, action_high: torch.Tensor,
                   hidden: Sequence[int] = (256, 256)) -> ProbabilisticActor:
    """SAC's tanh-Gaussian actor pi(a | s) on the action box, as TorchRL's SAC example builds it.

    Args:
        obs_dim: state dimension d_s.
        action_low, action_high: the action box [d_a] (the tanh is rescaled to it).
        hidden: hidden layer widths.

    Returns:
        A ``ProbabilisticActor`` reading ``observation`` and writing ``action`` (the mode under
        ``ExplorationType.DETERMINISTIC``, a sample under ``RANDOM``).
    """
    action_dim = int(action_low.numel())
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=list(hidden), activation_class=nn.ReLU),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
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


def make_sac_qvalue(obs_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256)) -> ValueOperator:
    """SAC's critic Q(s, a): an MLP on [observation, action] writing ``state_action_value``."""
    net = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)
    return ValueOperator(module=net, in_keys=["observation", "action"])
