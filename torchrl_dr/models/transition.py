"""The transition layer of a delta world model: box normalisation, state deltas, angles, TensorDict face.

A world model in this project (the exact GP of :mod:`torchrl_dr.models.gp`) does not learn
s' = f(s, a) in simulator units. It learns the *normalised state delta* on *normalised inputs*
(reference notes section 1, the BARL convention the paper reuses):

    x = [s̃, ã],  s̃ = 2 (s - s_low) / (s_high - s_low) - 1,  ã likewise in the action box
    y = 2 · unwrap(s' - s) / (s_high - s_low)      (angle components of s' - s wrapped to [-π, π))
    s' = s + y · (s_high - s_low) / 2               (angle components wrapped back to [-π, π))

:class:`DeltaTransitionModel` holds those boxes and the angle mask as buffers and implements the
mapping both ways (:meth:`~DeltaTransitionModel.normalize_input`,
:meth:`~DeltaTransitionModel.denormalize_input`, :meth:`~DeltaTransitionModel.normalize_delta`,
:meth:`~DeltaTransitionModel.denormalize_delta`), the state-unit prediction
(:meth:`~DeltaTransitionModel.predict`) and the TensorDict forward (``observation``, ``action`` ->
``("next", "observation")``, ``("next", "observation_std")``). A subclass supplies only
:meth:`~DeltaTransitionModel.posterior`, the mean and variance of y at x.

The buffers keep the names and the order they had inside the GP (``state_low``, ``state_high``,
``action_low``, ``action_high``, ``angle_mask``), so saved GP state dicts load unchanged and
produce the same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_dr.angles import wrap_angle

__all__ = ["DeltaTransitionModel", "box_to_unit", "unit_to_box", "as_vector", "check_finite", "check_dim",
           "check_device"]

DTYPE = torch.float64


def as_vector(value: Sequence[float] | torch.Tensor | float, dim: int, name: str) -> torch.Tensor:
    """A float64 vector [dim] from a sequence, tensor or scalar (a scalar is broadcast).

    Raises:
        ValueError: wrong number of entries or non-finite values.
    """
    t = torch.as_tensor(value, dtype=DTYPE).flatten().clone()
    if t.numel() == 1 and dim != 1:
        t = t.expand(dim).clone()
    if t.shape != (dim,):
        raise ValueError(f"{name} must have {dim} entries, got shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    return t


def check_finite(t: torch.Tensor, name: str) -> None:
    """Raises ``ValueError`` naming ``name`` and the count if ``t`` holds NaN or inf."""
    if not torch.isfinite(t).all():
        bad = (~torch.isfinite(t)).sum().item()
        raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN or inf); expected finite data")


def check_dim(t: torch.Tensor, dim: int, name: str) -> None:
    """Raises ``ValueError`` unless ``t`` is a tensor with trailing dimension ``dim``."""
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{name} must be a tensor, got {type(t).__name__}")
    if t.ndim == 0 or t.shape[-1] != dim:
        raise ValueError(f"{name} must have trailing dim {dim}, got shape {tuple(t.shape)}")


def check_device(device: torch.device, where: str, **tensors: torch.Tensor | None) -> None:
    """Raises ``ValueError`` naming every tensor of ``tensors`` that is not on ``device``.

    The models, the collector, the learned env, the planners and the radius rules compute where
    their own buffers live and never move a caller's tensors silently: a CPU tensor given to a
    model on CUDA (or the reverse) is refused here, before any work, instead of failing deep in a
    kernel (or being copied behind the caller's back). Non-tensors (``None``, floats) are skipped.

    Args:
        device: where the tensors must be (the callee's device).
        where: the callee, for the message (e.g. ``"GPDynamicsModel.posterior"``).
        **tensors: the tensors by argument name.

    Raises:
        ValueError: some tensor is on another device; the message names each one and its device.
    """
    wrong = [f"{name} on {t.device}" for name, t in tensors.items()
             if isinstance(t, torch.Tensor) and t.device != device]
    if wrong:
        raise ValueError(f"{where} computes on {device}, got {', '.join(wrong)}; move the inputs there "
                         f"(tensor.to({str(device)!r})) or the model to theirs")


def box_to_unit(x: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Maps the box [low, high] linearly onto [-1, 1] (float64, no clipping)."""
    return 2 * (x.to(DTYPE) - low) / (high - low) - 1


def unit_to_box(u: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`box_to_unit` (float64)."""
    return (u.to(DTYPE) + 1) / 2 * (high - low) + low


class DeltaTransitionModel(TensorDictModuleBase):
    """Base of a TensorDict world model that learns normalised state deltas (see the module docstring).

    Subclasses implement :meth:`posterior` (mean and variance of the normalised delta y at
    normalised inputs x); this class maps simulator units to and from those, and is the
    TensorDict face: ``model(td)`` reads ``in_keys`` (observation [..., ds], action [..., da]) and
    writes ``out_keys`` (next state [..., ds], its std [..., ds] when ``compute_std``).

    Args:
        state_low: lower bounds of the state box [ds] (used to normalise to [-1, 1]).
        state_high: upper bounds of the state box [ds].
        action_low: lower bounds of the action box [da].
        action_high: upper bounds of the action box [da].
        angle_dims: state indices that are angles in [-π, π] (unwrapped in deltas, wrapped back).
        in_keys: (observation key, action key).
        out_keys: (next-state key, next-state-std key).
        compute_std: whether :meth:`forward` also computes the std.

    Raises:
        ValueError: empty or non-finite boxes, a high bound not above its low bound, an angle index
            out of range, or not two in / out keys.
    """

    def __init__(
        self,
        state_low: Sequence[float] | torch.Tensor, state_high: Sequence[float] | torch.Tensor,
        action_low: Sequence[float] | torch.Tensor, action_high: Sequence[float] | torch.Tensor,
        angle_dims: Sequence[int] = (),
        in_keys: Sequence[NestedKey] = ("observation", "action"),
        out_keys: Sequence[NestedKey] = (("next", "observation"), ("next", "observation_std")),
        compute_std: bool = True,
    ) -> None:
        super().__init__()
        s_low = torch.as_tensor(state_low, dtype=DTYPE).flatten()
        ds = s_low.numel()
        a_low = torch.as_tensor(action_low, dtype=DTYPE).flatten()
        da = a_low.numel()
        if ds == 0 or da == 0:
            raise ValueError(f"state and action bounds must be non-empty, got ds={ds}, da={da}")
        s_low = as_vector(s_low, ds, "state_low")
        s_high = as_vector(state_high, ds, "state_high")
        a_low = as_vector(a_low, da, "action_low")
        a_high = as_vector(action_high, da, "action_high")
        for name, lo, hi in (("state", s_low, s_high), ("action", a_low, a_high)):
            if not bool((hi > lo).all()):
                raise ValueError(f"{name}_high must exceed {name}_low everywhere, got {lo.tolist()} / {hi.tolist()}")
        angle_dims = tuple(int(i) for i in angle_dims)
        for i in angle_dims:
            if not 0 <= i < ds:
                raise ValueError(f"angle_dims entry {i} out of range for state_dim {ds}")
        if len(in_keys) != 2 or len(out_keys) != 2:
            raise ValueError(f"in_keys and out_keys need two entries each, got {in_keys}, {out_keys}")
        self.state_dim, self.action_dim = ds, da
        self.input_dim, self.output_dim = ds + da, ds
        self.angle_dims = angle_dims
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)
        self.compute_std = compute_std
        self.register_buffer("state_low", s_low)
        self.register_buffer("state_high", s_high)
        self.register_buffer("action_low", a_low)
        self.register_buffer("action_high", a_high)
        mask = torch.zeros(ds, dtype=torch.bool)
        mask[list(angle_dims)] = True
        self.register_buffer("angle_mask", mask)

    @property
    def device(self) -> torch.device:
        """Where the model's buffers live (and its inputs must be): moved by ``.to(device)``."""
        return self.state_low.device

    # ------------------------------------------------------------------ the model's own part
    def posterior(
        self, x: torch.Tensor, return_var: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Mean and variance of the normalised delta y at normalised inputs x (subclasses).

        Args:
            x: normalised inputs [..., ds + da].
            return_var: whether to compute the variance.

        Returns:
            ``(mean, var)`` each [..., ds] float64 (``var`` None when not requested).
        """
        raise NotImplementedError(f"{type(self).__name__} must implement posterior(x, return_var)")

    # ------------------------------------------------------------------ normalisation
    _check_dim = staticmethod(check_dim)

    def normalize_input(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Maps (s, a) from their boxes to normalised inputs x (box -> [-1, 1], no clipping).

        Args:
            state: [..., ds].
            action: [..., da].

        Returns:
            x = [s̃, ã] [..., ds + da] float64.

        Raises:
            ValueError: a wrong trailing dimension, or NaN/inf in ``state`` or ``action``.
        """
        check_dim(state, self.state_dim, "state")
        check_dim(action, self.action_dim, "action")
        check_device(self.device, f"{type(self).__name__}.normalize_input", state=state, action=action)
        check_finite(state, "state")
        check_finite(action, "action")
        s = box_to_unit(state, self.state_low, self.state_high)
        a = box_to_unit(action, self.action_low, self.action_high)
        lead = torch.broadcast_shapes(s.shape[:-1], a.shape[:-1])
        return torch.cat([s.expand(*lead, self.state_dim), a.expand(*lead, self.action_dim)], -1)

    def denormalize_input(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inverse of :meth:`normalize_input`.

        Args:
            x: normalised inputs [..., ds + da].

        Returns:
            ``(state, action)`` in float64.
        """
        check_dim(x, self.input_dim, "x")
        check_device(self.device, f"{type(self).__name__}.denormalize_input", x=x)
        x = x.to(DTYPE)
        s = unit_to_box(x[..., : self.state_dim], self.state_low, self.state_high)
        a = unit_to_box(x[..., self.state_dim :], self.action_low, self.action_high)
        return s, a

    def normalize_delta(self, state: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """Normalised state change y = 2·(s' - s) / (high - low), angle deltas unwrapped first.

        Args:
            state: [..., ds].
            next_state: [..., ds].

        Returns:
            y [..., ds] float64.
        """
        check_dim(state, self.state_dim, "state")
        check_dim(next_state, self.state_dim, "next_state")
        check_device(self.device, f"{type(self).__name__}.normalize_delta", state=state, next_state=next_state)
        delta = next_state.to(DTYPE) - state.to(DTYPE)
        delta = torch.where(self.angle_mask, wrap_angle(delta), delta)
        return 2 * delta / (self.state_high - self.state_low)

    def denormalize_delta(self, state: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Next state s + y·(high - low)/2, angles wrapped back to [-π, π).

        Args:
            state: [..., ds].
            y: normalised deltas [..., ds].

        Returns:
            next state [..., ds] float64.
        """
        check_device(self.device, f"{type(self).__name__}.denormalize_delta", state=state, y=y)
        nxt = state.to(DTYPE) + y.to(DTYPE) * (self.state_high - self.state_low) / 2
        return torch.where(self.angle_mask, wrap_angle(nxt), nxt)

    def std_to_state_units(self, var: torch.Tensor) -> torch.Tensor:
        """Std in state units, √var · (high - low) / 2, of a variance of the normalised delta [..., ds]."""
        return var.sqrt() * (self.state_high - self.state_low) / 2

    # ------------------------------------------------------------------ prediction, TensorDict face
    def predict(
        self, state: torch.Tensor, action: torch.Tensor, return_std: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Predicted next state (the posterior mean mapped to state units) and its std in state units.

        Args:
            state: [..., ds].
            action: [..., da] (broadcast against ``state``'s leading dims).
            return_std: whether to compute the std.

        Returns:
            ``(next_state, std)`` in ``state``'s dtype, each [..., ds] (std None if not requested).
        """
        x = self.normalize_input(state, action)
        mean, var = self.posterior(x, return_var=return_std)
        lead = x.shape[:-1]
        s = state.to(DTYPE).expand(*lead, self.state_dim)
        nxt = self.denormalize_delta(s, mean).to(state.dtype)
        std = None
        if return_std:
            std = self.std_to_state_units(var).to(state.dtype)
        return nxt, std

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the predicted next state (and its std if ``compute_std``) into ``tensordict``.

        Args:
            tensordict: holds ``in_keys`` (observation [..., ds], action [..., da]).

        Returns:
            the same TensorDict with ``out_keys`` written.

        Raises:
            KeyError: an in key is missing.
        """
        obs = tensordict.get(self.in_keys[0], None)
        act = tensordict.get(self.in_keys[1], None)
        for key, value in zip(self.in_keys, (obs, act)):
            if value is None:
                raise KeyError(f"{type(self).__name__} reads {key!r}, which the TensorDict lacks")
        nxt, std = self.predict(obs, act, return_std=self.compute_std)
        tensordict.set(self.out_keys[0], nxt)
        if std is not None:
            tensordict.set(self.out_keys[1], std)
        return tensordict
