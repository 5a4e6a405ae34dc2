"""The keys of offline transition data (docs/CONTRACTS.md, "Offline transition data").

Glossary (key -> paper symbol): ``observation`` s, ``action`` a, ``("next", "observation")``
s', ``("next", "reward")`` r(s, a, s'); with K-sample data ``("next", "observation_samples")``
the K next states s'_1..s'_K ~ P_f_hat(s, a) and ``("next", "reward_samples")`` their rewards.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TRANSITION_KEYS", "K_SAMPLE_KEYS", "HISTORY_KEYS", "wants_history"]

#: the entries of one transition every dataset and replay buffer of the project holds.
TRANSITION_KEYS: tuple[Any, ...] = (
    "observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
    ("next", "terminated"), ("next", "truncated"),
)

#: keys of the K next-state samples a ``GPModelEnv(num_samples=K)`` writes every step.
K_SAMPLE_KEYS: tuple[tuple[str, str], ...] = (("next", "observation_samples"), ("next", "reward_samples"))

#: what a policy with memory reads besides ``observation`` (the evaluation harness writes them when a
#: policy's ``in_keys`` name them): the previous state s_(t-1) and the action applied there a_(t-1);
#: at t = 0 they are s_0 and the centre of the action box (the zero action).
HISTORY_KEYS: tuple[str, str] = ("prev_observation", "prev_action")


def wants_history(policy: Any) -> bool:
    """Whether ``policy`` reads the previous state and action (its ``in_keys`` hold :data:`HISTORY_KEYS`)."""
    keys = list(getattr(policy, "in_keys", None) or ())
    return all(k in keys for k in HISTORY_KEYS)
