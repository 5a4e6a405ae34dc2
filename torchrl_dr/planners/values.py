"""Value approximators V(s) for robust fitted value iteration (:mod:`torchrl_dr.planners.fvi`).

Each value function has ``__call__(states [..., ds]) -> [...]`` (float64), ``fit(states, targets)``
(one fitted iteration: regress V on the backed-up targets), and ``state_dict()`` /
``load_state_dict()`` holding tensors only (so planner checkpoints load with
``torch.load(weights_only=True)``).

* :class:`GridValueFunction`: multilinear interpolation on a regular grid of the state box, fitted
  as an averager (a non-expansion, so the iteration contracts). Angle dimensions are periodic.
  For low-dimensional states (Pendulum, Cartpole).
* :class:`MLPValueFunction`: an MLP (:class:`torchrl.modules.MLP`) of the normalised state with
  angles fed as (cos, sin), fitted by Adam, warm-started from the previous iterate (the previous
  iterate is the target of the backup: a hard target swap per iteration). For high-dimensional
  states (Reacher).

Device: both move with ``.to(device)`` (the MLP is an ``nn.Module``; the grid moves its tensors)
and then read states on that device and return values there. Their ``state_dict()`` holds CPU
tensors whatever the device (a device-free checkpoint), and ``load_state_dict`` moves a state
onto the value function's device. The MLP's initial weights are drawn on the CPU and its
minibatch order from a CPU generator, so a fit on any device sees the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import torch
from torch import nn
from torchrl.modules import MLP

from torchrl_dr.checkpointing import tensors_to

__all__ = ["ValueFunction", "GridValueFunction", "MLPValueFunction"]

_DTYPE = torch.float64


class ValueFunction(Protocol):
    """What the planner needs of a value function V."""

    def __call__(self, states: torch.Tensor) -> torch.Tensor: ...

    def fit(self, states: torch.Tensor, targets: torch.Tensor) -> None:
        """Regresses V on (states [M, ds], targets [M])."""
        ...

    def to(self, device: str | torch.device) -> Any:
        """Moves the value function (and returns it)."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> Any: ...


def _check_targets(targets: torch.Tensor, n: int) -> torch.Tensor:
    y = targets.to(_DTYPE).reshape(-1)
    if y.numel() != n:
        raise ValueError(f"targets must have {n} entries, got {y.numel()}")
    if not torch.isfinite(y).all():
        raise ValueError("targets contain NaN or inf; expected finite backed-up values")
    return y


class GridValueFunction:
    """V on a regular grid of the state box, multilinear interpolation between nodes.

    Outside the box coordinates are clamped to it (constant extrapolation); angle dimensions
    (``periodic_dims``, box [-pi, pi]) wrap around instead. :meth:`fit` is an *averager*
    (Gordon, 1995): every node becomes the interpolation-weighted mean of the targets near it,
    shrunk towards its previous value by ``ridge``. A least-squares fit of the same
    interpolant is not a non-expansion and makes fitted value iteration diverge on scattered
    states (measured on Pendulum); the averager keeps the backup a gamma-contraction. At the
    nodes themselves (states = :meth:`nodes`) the fit is exact.

    Args:
        low: state lower bounds [ds].
        high: state upper bounds [ds].
        num_points: nodes per dimension (int or one per dimension), >= 2.
        periodic_dims: state indices that are angles (periodic with period high - low).
        ridge: weight of a node's previous value against new targets (> 0 keeps nodes no
            target reaches at their previous value).
        device: where the grid lives (see :meth:`to`).
    """

    def __init__(
        self,
        low: Sequence[float] | torch.Tensor,
        high: Sequence[float] | torch.Tensor,
        num_points: int | Sequence[int],
        periodic_dims: Sequence[int] = (),
        ridge: float = 1e-6,
        device: str | torch.device = "cpu",
    ) -> None:
        self.low = torch.as_tensor(low, dtype=_DTYPE).reshape(-1)
        self.high = torch.as_tensor(high, dtype=_DTYPE).reshape(-1)
        ds = self.low.numel()
        if not bool((self.high > self.low).all()):
            raise ValueError(f"high must exceed low, got {self.low.tolist()} / {self.high.tolist()}")
        pts = [int(num_points)] * ds if isinstance(num_points, int) else [int(p) for p in num_points]
        if len(pts) != ds or min(pts) < 2:
            raise ValueError(f"num_points must be >= 2 for each of the {ds} dims, got {pts}")
        if ridge <= 0 or not math.isfinite(ridge):
            raise ValueError(f"ridge must be finite and > 0, got {ridge}")
        self.periodic = torch.zeros(ds, dtype=torch.bool)
        for i in periodic_dims:
            if not 0 <= i < ds:
                raise ValueError(f"periodic dim {i} out of range for {ds} state dims")
            self.periodic[i] = True
        self.num_points = torch.tensor(pts)
        # periodic dims: the last node coincides with the first, so cells = points there
        self.cells = torch.where(self.periodic, self.num_points, self.num_points - 1)
        strides = torch.ones(ds, dtype=torch.long)
        for i in range(ds - 2, -1, -1):
            strides[i] = strides[i + 1] * self.num_points[i + 1]
        self.strides = strides
        self.size = int(torch.prod(self.num_points))
        self.values = torch.zeros(self.size, dtype=_DTYPE)
        self.ridge = float(ridge)
        self._corners = torch.cartesian_prod(*[torch.tensor([0, 1])] * ds).reshape(-1, ds)  # [2^ds, ds]
        self.device = torch.device("cpu")
        self.to(device)

    def to(self, device: str | torch.device) -> "GridValueFunction":
        """Moves the grid's tensors (node values, box, index arithmetic) to ``device``; returns self.

        States passed to :meth:`__call__` / :meth:`fit` must then live on ``device``.
        """
        dev = torch.device(device)
        for name in ("low", "high", "periodic", "num_points", "cells", "strides", "values", "_corners"):
            setattr(self, name, getattr(self, name).to(dev))
        self.device = dev
        return self

    def nodes(self) -> torch.Tensor:
        """Coordinates of every node [size, ds] (the order of :attr:`values`, on the grid's device)."""
        axes = []
        for i in range(self.low.numel()):
            span = (self.high[i] - self.low[i]) / self.cells[i]
            axes.append(self.low[i] + span * torch.arange(int(self.num_points[i]), dtype=_DTYPE, device=self.device))
        return torch.cartesian_prod(*axes).reshape(self.size, -1)

    def _weights(self, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat node indices [N, 2^ds] and weights [N, 2^ds] of the multilinear interpolation."""
        s = states.to(_DTYPE).reshape(-1, self.low.numel())
        u = (s - self.low) / (self.high - self.low)  # in [0, 1] inside the box
        u = torch.where(self.periodic, torch.remainder(u, 1.0), u.clamp(0.0, 1.0))
        pos = u * self.cells
        base = torch.minimum(torch.floor(pos).long(), self.cells - 1)  # u = 1 on a non-periodic dim: last cell
        frac = pos - base
        idx = base[:, None, :] + self._corners[None]  # [N, C, ds]
        idx = torch.where(self.periodic, torch.remainder(idx, self.num_points), idx)
        w = torch.where(self._corners[None].bool(), frac[:, None, :], 1 - frac[:, None, :]).prod(-1)
        return (idx * self.strides).sum(-1), w

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        """V(s) for states [..., ds], shape [...] (float64).

        Raises:
            ValueError: ``states`` on another device than the node values.
        """
        if states.device != self.values.device:
            raise ValueError(f"GridValueFunction computes on {self.values.device}, got states on {states.device}; "
                             "move them there")
        lead = states.shape[:-1]
        flat, w = self._weights(states)
        return (self.values[flat] * w).sum(-1).reshape(lead)

    def fit(self, states: torch.Tensor, targets: torch.Tensor) -> None:
        """Averager fit: v_g <- (sum_i w_ig y_i + ridge v_g) / (sum_i w_ig + ridge)."""
        flat, w = self._weights(states)
        y = _check_targets(targets, flat.shape[0])
        num = torch.zeros_like(self.values).index_add_(0, flat.reshape(-1), (w * y[:, None]).reshape(-1))
        den = torch.zeros_like(self.values).index_add_(0, flat.reshape(-1), w.reshape(-1))
        self.values = (num + self.ridge * self.values) / (den + self.ridge)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The node values (the only state), on the CPU."""
        return {"values": self.values.to("cpu", copy=True)}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restores :meth:`state_dict`.

        Raises:
            ValueError: if the saved grid has another size or non-finite values.
        """
        values = state["values"]
        if values.shape != self.values.shape or not torch.isfinite(values).all():
            raise ValueError(f"grid values must be finite of shape {tuple(self.values.shape)}, got {tuple(values.shape)}")
        self.values = values.to(self.device, _DTYPE).clone()


class MLPValueFunction(nn.Module):
    """V as an MLP of the normalised state (angles as cos / sin), fitted by Adam.

    Features: the non-angle state dims normalised to [-1, 1] by the state box, then (cos, sin) of
    every angle dim: ``ds + len(angle_dims)`` inputs, continuous across +-pi.

    Args:
        low: state lower bounds [ds].
        high: state upper bounds [ds].
        angle_dims: angle state indices (fed as cos, sin).
        hidden: hidden widths.
        epochs: passes over the targets per :meth:`fit`.
        batch_size: minibatch size.
        lr: Adam learning rate.
        seed: seed of the initial weights and of the minibatch order.

    Move it with ``.to(device)`` before the first :meth:`fit` (Adam's state then follows the
    parameters it was built on).
    """

    def __init__(
        self,
        low: Sequence[float] | torch.Tensor,
        high: Sequence[float] | torch.Tensor,
        angle_dims: Sequence[int] = (),
        hidden: Sequence[int] = (128, 128),
        epochs: int = 20,
        batch_size: int = 256,
        lr: float = 1e-3,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32).reshape(-1))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32).reshape(-1))
        ds = self.low.numel()
        if not bool((self.high > self.low).all()):
            raise ValueError(f"high must exceed low, got {self.low.tolist()} / {self.high.tolist()}")
        mask = torch.zeros(ds, dtype=torch.bool)
        for i in angle_dims:
            if not 0 <= int(i) < ds:
                raise ValueError(f"angle dim {i} out of range for {ds} state dims")
            mask[int(i)] = True
        if epochs < 1 or batch_size < 1 or not lr > 0:
            raise ValueError(f"epochs, batch_size must be >= 1 and lr > 0, got {epochs}, {batch_size}, {lr}")
        self.register_buffer("angle_mask", mask)
        self.num_features = ds + int(mask.sum())
        gen = torch.Generator().manual_seed(int(seed))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
            self.net = MLP(in_features=self.num_features, out_features=1, num_cells=list(hidden),
                           activation_class=nn.ReLU)
        self.epochs, self.batch_size = int(epochs), int(batch_size)
        self.optim = torch.optim.Adam(self.net.parameters(), lr=lr)
        self._gen = gen

    def features(self, s: torch.Tensor) -> torch.Tensor:
        """Network inputs [..., ds + num_angles] for states [..., ds]."""
        s = s.to(torch.float32)
        norm = 2 * (s - self.low) / (self.high - self.low) - 1
        ang = s[..., self.angle_mask]
        return torch.cat([norm[..., ~self.angle_mask], ang.cos(), ang.sin()], -1)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """V(s) for states [..., ds], shape [...] (float64).

        Raises:
            ValueError: ``states`` on another device than the network.
        """
        if states.device != self.low.device:
            raise ValueError(f"MLPValueFunction computes on {self.low.device}, got states on {states.device}; "
                             "move them there")
        with torch.no_grad():
            return self.net(self.features(states))[..., 0].to(_DTYPE)

    def fit(self, states: torch.Tensor, targets: torch.Tensor) -> None:
        """A few epochs of Adam on the squared error, warm-started."""
        x = self.features(states.reshape(-1, self.low.numel()))
        y = _check_targets(targets, x.shape[0]).to(torch.float32)
        n = x.shape[0]
        for _ in range(self.epochs):
            perm = torch.randperm(n, generator=self._gen).to(x.device)
            for i in range(0, n, self.batch_size):
                b = perm[i : i + self.batch_size]
                loss = (self.net(x[b])[..., 0] - y[b]).pow(2).mean()
                self.optim.zero_grad()
                loss.backward()
                self.optim.step()

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:  # type: ignore[override]
        """Weights, Adam state and the minibatch generator (all tensors / plain containers, on the CPU)."""
        return tensors_to({"net": self.net.state_dict(), "optim": self.optim.state_dict(),
                           "generator": self._gen.get_state()}, "cpu")

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:  # type: ignore[override]
        """Restores :meth:`state_dict` (bit-identical continuation of :meth:`fit`) onto the module's device.

        The weights are copied into the parameters where they live and Adam casts its moments to
        them, so a CPU state loads into a module on any device.
        """
        self.net.load_state_dict(state["net"], strict=strict)
        self.optim.load_state_dict(state["optim"])
        self._gen.set_state(state["generator"])
