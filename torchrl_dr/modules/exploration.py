"""Exploration: the paper's epsilon-greedy data rule.

Glossary: ``epsilon`` is the random-action probability of the epsilon-greedy data rule
(0.3 / 0.5 in the paper).

Why not TorchRL's ``EGreedyModule``: it draws its coin flips with ``torch.rand`` and its random
actions with ``spec.rand()``, both from torch's *global* generator, and only where the policy
runs under ``ExplorationType.RANDOM``; it takes no ``torch.Generator``. This rule draws the coin
and a uniform action for every state from its own generator, in that order, on every step
(whether or not the uniform action is used) and runs the greedy policy deterministically. Every
offline dataset of the project (and so the content of every ``dataset_*`` artefact and every
result trained on it) follows from that stream; ``EGreedyModule`` cannot reproduce it, so
swapping would change every dataset. The rule stays hand-written (17 lines).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["EpsilonGreedy"]


class EpsilonGreedy(nn.Module):
    """The data rule of the paper: with probability epsilon a uniform action, else the policy's.

    Args:
        policy: TensorDict callable (``observation`` -> ``action``), run deterministically.
        action_low, action_high: the action box [d_a].
        epsilon: random-action probability in [0, 1].
        generator: generator of the coin flips and the uniform actions.
    """

    def __init__(self, policy: Callable[[TensorDictBase], TensorDictBase], action_low: torch.Tensor,
                 action_high: torch.Tensor, epsilon: float, generator: torch.Generator) -> None:
        super().__init__()
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be a probability in [0, 1], got {epsilon}")
        self.policy = policy
        self.low, self.high, self.epsilon, self.generator = action_low, action_high, float(epsilon), generator

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``action`` (epsilon-greedy) into ``tensordict``."""
        shape = (*tensordict.batch_size, self.low.numel())
        coin = torch.rand(tensordict.batch_size, generator=self.generator)
        uniform = self.low + (self.high - self.low) * torch.rand(shape, generator=self.generator)
        if self.epsilon < 1.0:
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                greedy = self.policy(tensordict.select("observation")).get("action")
        else:
            greedy = uniform
        action = torch.where((coin < self.epsilon).unsqueeze(-1), uniform.to(greedy.dtype), greedy)
        tensordict.set("action", action)
        return tensordict
