"""How the losses are built the TorchRL way: from specs, from the user's TensorDictModules, and
their value estimator.

* :func:`resolve_spaces` turns ``action_spec`` / ``observation_spec`` (TorchRL ``Bounded`` /
  ``Unbounded`` specs, or a ``Composite`` holding the observation key) into the dimensions and
  box bounds the losses were built from before, and checks them against explicitly given ones.
* :class:`TensorDictCall` lets a user's :class:`tensordict.nn.TensorDictModuleBase` (e.g. a
  ``TensorDictModule`` around a ``torchrl.modules.MLP``) stand in for a network the losses call
  positionally as ``net(features, action)``.
* :func:`as_bounds` reads a (low, high) box; :func:`clip_to_value_range` projects values onto
  [0, 1 / (1 - gamma)], the range of every V with rewards in [0, 1].
* :class:`BackupEstimator` is what ``loss.value_estimator`` returns: the loss's own one-step (TD0,
  possibly robust) backup as a TorchRL ``ValueEstimatorBase``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.objectives.value.advantages import ValueEstimatorBase

__all__ = ["resolve_spaces", "spec_bounds", "as_bounds", "clip_to_value_range", "TensorDictCall", "as_network", "BackupEstimator",
           "BackupLoss"]


def clip_to_value_range(value: Tensor, gamma: float | Tensor) -> Tensor:
    """Projects values onto [0, 1 / (1 - gamma)], the range of every V with rewards in [0, 1].

    The ``value_clip`` of the backups (:class:`~torchrl_dr.objectives.fqi.FQILoss`,
    :class:`~torchrl_dr.objectives.rfqi.RFQILoss`) and the ``floor_clip`` of RFQI's state-sample floor, in the losses and in the stacked trainer;
    ``gamma`` may be a tensor broadcast against ``value`` (one discount per stacked run).
    """
    gamma = torch.as_tensor(gamma, dtype=value.dtype, device=value.device)
    return torch.minimum(value.clamp_min(0.0), 1.0 / (1.0 - gamma))


def as_bounds(bounds: Sequence | None, name: str) -> tuple[Tensor, Tensor]:
    """A (low, high) pair as two flat float32 tensors (the boxes the losses normalise with).

    Raises:
        ValueError: when ``bounds`` is not a (low, high) pair.
    """
    if bounds is None or len(bounds) != 2:
        raise ValueError(f"{name} must be a (low, high) pair, got {bounds!r}")
    low = torch.as_tensor(bounds[0], dtype=torch.float32).flatten()
    high = torch.as_tensor(bounds[1], dtype=torch.float32).flatten()
    return low, high


class BackupLoss(Protocol):
    """What :class:`BackupEstimator` reads of its loss (``FQILoss`` and ``RFQILoss`` are such losses)."""

    gamma: float

    def backup_target(self, tensordict: TensorDictBase) -> Tensor:
        """The loss's (robust) TD0 target of every transition, [*batch]."""


def _leaf_spec(spec: TensorSpec, key: NestedKey, what: str) -> TensorSpec:
    if isinstance(spec, Composite):
        if key not in spec.keys(True, True):
            raise ValueError(f"{what} is a Composite without the key {key!r} (keys {list(spec.keys(True, True))})")
        spec = spec[key]
    if not isinstance(spec, TensorSpec) or spec.shape is None or len(spec.shape) == 0:
        raise ValueError(f"{what} must be a TorchRL spec with a trailing feature dimension, got {spec!r}")
    return spec


def spec_bounds(spec: TensorSpec, what: str) -> tuple[Tensor, Tensor] | None:
    """The (low, high) box [d] of a ``Bounded`` spec (None for an unbounded one).

    Leading (batch) dimensions of the spec are accepted when the box is the same along them.

    Raises:
        ValueError: a box that differs along the leading dimensions, or infinite bounds.
    """
    if not isinstance(spec, Bounded):
        return None  # Unbounded (its "box" is the dtype's range) or another kind of spec
    d = spec.shape[-1]
    low = torch.as_tensor(spec.space.low).expand(spec.shape).reshape(-1, d)
    high = torch.as_tensor(spec.space.high).expand(spec.shape).reshape(-1, d)
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise ValueError(f"{what} is Bounded with non-finite bounds {low[0].tolist()} / {high[0].tolist()}")
    if not (bool((low == low[0]).all()) and bool((high == high[0]).all())):
        raise ValueError(f"{what} has a box that changes along its leading dims {tuple(spec.shape[:-1])}")
    return low[0].clone(), high[0].clone()


def _same_bounds(a: Sequence, b: tuple[Tensor, Tensor]) -> bool:
    lo = torch.as_tensor(a[0], dtype=torch.float32).flatten()
    hi = torch.as_tensor(a[1], dtype=torch.float32).flatten()
    return lo.shape == b[0].shape and bool((lo == b[0].float()).all()) and bool((hi == b[1].float()).all())


def resolve_spaces(
    observation_dim: int | None,
    action_dim: int | None,
    action_bounds: Sequence | None,
    observation_bounds: Sequence | None,
    action_spec: TensorSpec | None,
    observation_spec: TensorSpec | None,
    observation_key: NestedKey = "observation",
) -> tuple[int, int, Sequence, Sequence | None]:
    """Dimensions and boxes of a loss, from dims / bound tuples, from specs, or both (then they must agree).

    Args:
        observation_dim: d_s (or None: from ``observation_spec``).
        action_dim: d_a (or None: from ``action_spec``).
        action_bounds: (low, high) of the action box (or None: from ``action_spec``, which must
            then be bounded).
        observation_bounds: optional (low, high) of the observation box (or None: from a bounded
            ``observation_spec``; an unbounded one leaves it None).
        action_spec: TorchRL spec of the action (``Bounded``), or a ``Composite`` holding ``"action"``.
        observation_spec: TorchRL spec of the observation, or a ``Composite`` holding
            ``observation_key`` (e.g. ``env.observation_spec``).
        observation_key: the observation entry of a ``Composite`` observation spec.

    Returns:
        ``(observation_dim, action_dim, action_bounds, observation_bounds)``.

    Raises:
        ValueError: missing information, an unbounded action spec without ``action_bounds``, or
            explicit values that contradict the specs.
    """
    if action_spec is not None:
        spec = _leaf_spec(action_spec, "action", "action_spec")
        d = int(spec.shape[-1])
        if action_dim is not None and int(action_dim) != d:
            raise ValueError(f"action_dim={action_dim} contradicts action_spec (trailing dim {d})")
        action_dim = d
        box = spec_bounds(spec, "action_spec")
        if box is None and action_bounds is None:
            raise ValueError("action_spec must be bounded (a TorchRL Bounded spec): the losses normalise actions "
                             "to [-1, 1] from its box; or pass action_bounds")
        if box is not None:
            if action_bounds is not None and not _same_bounds(action_bounds, box):
                raise ValueError(f"action_bounds={action_bounds!r} contradict action_spec's box {box}")
            action_bounds = box if action_bounds is None else action_bounds
    if observation_spec is not None:
        spec = _leaf_spec(observation_spec, observation_key, "observation_spec")
        d = int(spec.shape[-1])
        if observation_dim is not None and int(observation_dim) != d:
            raise ValueError(f"observation_dim={observation_dim} contradicts observation_spec (trailing dim {d})")
        observation_dim = d
        box = spec_bounds(spec, "observation_spec")
        if box is not None:
            if observation_bounds is not None and not _same_bounds(observation_bounds, box):
                raise ValueError(f"observation_bounds={observation_bounds!r} contradict observation_spec's box {box}")
            observation_bounds = box if observation_bounds is None else observation_bounds
    if observation_dim is None or action_dim is None:
        raise ValueError("give observation_dim and action_dim, or observation_spec and action_spec to read them from")
    if action_bounds is None:
        raise ValueError("give action_bounds=(low, high) or a bounded action_spec")
    return int(observation_dim), int(action_dim), action_bounds, observation_bounds


class TensorDictCall(nn.Module):
    """Calls a TensorDict module positionally: ``net(features, action) -> tensor``.

    The i-th positional tensor is written to the module's i-th in key (batch = the first tensor's
    leading dims), the module runs, and its first out key is returned. The losses give a critic
    or actor the *state features* φ(s) (normalised, angles as cos / sin; width ``feature_dim``)
    under the first in key and the normalised action under the second.

    Args:
        module: the TensorDict module (its parameters become this module's, under ``module.``).
        squeeze: drop a trailing singleton dimension of the output (a [B, 1] output read as [B]).

    Raises:
        ValueError: ``module`` is not a TensorDict module or has no out keys.
    """

    def __init__(self, module: TensorDictModuleBase, squeeze: bool = False) -> None:
        super().__init__()
        self.squeeze = bool(squeeze)
        if not isinstance(module, TensorDictModuleBase):
            raise ValueError(f"expected a TensorDictModuleBase, got {type(module).__name__}")
        if not module.out_keys:
            raise ValueError(f"{type(module).__name__} has no out_keys")
        self.module = module

    @property
    def in_keys(self) -> list[NestedKey]:
        return list(self.module.in_keys)

    def forward(self, *tensors: Tensor) -> Tensor:
        keys = self.in_keys
        if len(tensors) != len(keys):
            raise ValueError(f"the TensorDict module reads {len(keys)} keys {keys}, called with {len(tensors)} tensors")
        td = TensorDict(dict(zip(keys, tensors)), batch_size=tensors[0].shape[:-1])
        out = self.module(td).get(self.module.out_keys[0])
        if self.squeeze and out.ndim > 0 and out.shape[-1] == 1:
            out = out.squeeze(-1)
        return out


def as_network(net: nn.Module | None, squeeze: bool = False) -> nn.Module | None:
    """A TensorDict module wrapped in :class:`TensorDictCall`; a plain module (or None) as it is."""
    if isinstance(net, TensorDictModuleBase):
        return TensorDictCall(net, squeeze=squeeze)
    return net


class BackupEstimator(ValueEstimatorBase):
    """A loss's own one-step backup as a TorchRL value estimator (``loss.value_estimator``).

    FQI / RFQI compute their (robust) TD0 target themselves: :meth:`value_estimate` returns it for a
    batch of transitions, exactly the ``target_value`` the critic regresses on (the nominal mean
    backup for FQI, the robust target for RFQI), [*batch, 1]. Like a forward pass it draws
    decoder latents from the loss's generator. It holds no parameters or buffers (the loss's state
    dict is unchanged). It refers to the loss without registering it as a submodule, and the loss
    keeps it outside its submodules too, so copies and pickles of the loss carry a matching estimator.

    Args:
        loss: the FQI / RFQI loss.
    """

    @property
    def value_network(self) -> None:  # the critics live in the loss
        return None

    def __init__(self, loss: BackupLoss) -> None:
        super().__init__(value_network=None)
        self.__dict__["_loss"] = loss  # not a submodule: the loss owns the estimator, not the reverse

    @property
    def loss(self) -> BackupLoss:
        """The loss whose backup this estimates."""
        return self.__dict__["_loss"]

    @property
    def gamma(self) -> float:
        """The loss's discount γ."""
        return self.loss.gamma

    @torch.no_grad()
    def value_estimate(self, tensordict: TensorDictBase, target_params: Any = None, next_value: Any = None,
                       **kwargs: Any) -> Tensor:
        """The loss's target for every transition of ``tensordict`` (any batch shape), [*batch, 1]."""
        return self.loss.backup_target(tensordict).unsqueeze(-1)

    def forward(self, tensordict: TensorDictBase, *, params: Any = None, target_params: Any = None) -> TensorDictBase:
        """Writes :meth:`value_estimate` at ``value_target`` (``tensor_keys.value_target``)."""
        tensordict.set(self.tensor_keys.value_target, self.value_estimate(tensordict))
        return tensordict
