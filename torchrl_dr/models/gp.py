"""Multi-output exact GP dynamics model (the nominal-model estimate f̂_n = μ_n of the paper).

Glossary (code name -> paper symbol, Sec. 3 "Multi-output Gaussian process"):
    x = [s, a] normalised  -> x_i = (s_i, a_i), inputs in the normalised box [-1, 1]^(ds+da)
    y (normalised delta)   -> y_{i,l}: the l-th component of the normalised state change
    lengthscales [do, di]  -> ARD length-scales ℓ_l of the kernel of output l
    signal_std [do]        -> α_l, k_l(x, x') = α_l² exp(-½ Σ_j ((x_j - x'_j) / ℓ_lj)²)
    noise_std [do]         -> √λ, observation-noise std (λ = noise variance)
    L [do, n, n]           -> Cholesky factor of K_l + λ I (plus any jitter), one per output
    weights [do, n]        -> (K_l + λ I)^{-1} y_l
    posterior mean / var   -> μ_{n}(x, l) and σ²_{n}(x, l) (paper eqs. posterior mean/variance-multi)

Each output l is an independent exact GP (the multi-output kernel of the paper is block-diagonal
over outputs). The GP learns the *normalised state delta*: inputs and outputs are mapped linearly
from the simulator's box bounds to [-1, 1]; a delta is scaled by the half-width of its state box,
angle components of the delta are unwrapped (wrapped to [-π, π]) before scaling and the predicted
next angle is wrapped back to [-π, π].

All linear algebra is float64. The mean-only path (``posterior(x, return_var=False)``, used by
``GPModelEnv`` in mean mode) contracts cache-sized tiles of the kernel row with cached
w = (K + λI)^{-1} y and scaled training inputs; it is float64 too (same numbers up to rounding).
Adding data is an incremental (block) Cholesky update, never a
refit, and data may be added as *pending inputs* (targets still unknown): the posterior variance
does not depend on the targets, which is what MVR's batch mode uses.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_dr.angles import wrap_angle

if TYPE_CHECKING:
    from torchrl_dr.envs.simulator import Simulator

__all__ = ["GPDynamicsModel", "wrap_angle"]

_DTYPE = torch.float64
_BLOCK = 512


def _as_vector(value, dim: int, name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=_DTYPE).flatten().clone()
    if t.numel() == 1 and dim != 1:
        t = t.expand(dim).clone()
    if t.shape != (dim,):
        raise ValueError(f"{name} must have {dim} entries, got shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    return t


def _check_finite(t: torch.Tensor, name: str) -> None:
    if not torch.isfinite(t).all():
        bad = (~torch.isfinite(t)).sum().item()
        raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN or inf); expected finite data")


def solve_lower(L: torch.Tensor, B: torch.Tensor, block: int | None = None) -> torch.Tensor:
    """Blocked forward substitution ``L^{-1} B`` that works on strided views of ``L``.

    ``torch.linalg.solve_triangular`` copies non-contiguous factors (an O(n²) copy per call); the
    blocked form only copies the diagonal blocks and does the rest with strided matrix products.

    Args:
        L: lower-triangular factors [b, n, n] (may be a view into a larger buffer).
        B: right-hand sides [b, n, r].
        block: block size (default 128 for a few right-hand sides, else 512).

    Returns:
        ``L^{-1} B`` [b, n, r].
    """
    n = L.shape[-1]
    block = block or (128 if B.shape[-1] <= 8 else _BLOCK)
    X = torch.empty_like(B)
    for s in range(0, n, block):
        e = min(n, s + block)
        rhs = B[:, s:e]
        if s > 0:
            rhs = rhs - L[:, s:e, :s] @ X[:, :s]
        X[:, s:e] = torch.linalg.solve_triangular(L[:, s:e, s:e].contiguous(), rhs, upper=False)
    return X


def solve_upper_t(L: torch.Tensor, B: torch.Tensor, block: int = _BLOCK) -> torch.Tensor:
    """Blocked backward substitution ``L^{-T} B`` (see :func:`solve_lower`).

    Args:
        L: lower-triangular factors [b, n, n].
        B: right-hand sides [b, n, r].
        block: block size.

    Returns:
        ``L^{-T} B`` [b, n, r].
    """
    n = L.shape[-1]
    X = torch.empty_like(B)
    starts = list(range(0, n, block))
    for s in reversed(starts):
        e = min(n, s + block)
        rhs = B[:, s:e]
        if e < n:
            rhs = rhs - L[:, e:n, s:e].mT @ X[:, e:n]
        X[:, s:e] = torch.linalg.solve_triangular(
            L[:, s:e, s:e].mT.contiguous(), rhs, upper=True
        )
    return X


def cholesky_with_jitter(
    A: torch.Tensor, max_rel_jitter: float = 1e-2, what: str = "kernel matrix", scale: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cholesky factors of a batch of SPD matrices, escalating diagonal jitter on failure.

    Jitter starts at 1e-10 × mean(diag) and grows ×10 per try up to ``max_rel_jitter`` × mean(diag)
    for the batch members whose factorisation fails or has a pivot below 1e-7 × √max(diag); each
    escalation emits a ``RuntimeWarning``.

    Args:
        A: matrices [b, q, q].
        max_rel_jitter: largest jitter relative to the mean diagonal before giving up.
        what: name used in messages.
        scale: [b] reference magnitude of the jitter and pivots (default: mean / max of diag(A));
            a Schur complement passes the diagonal of the unreduced kernel block.

    Returns:
        ``(L, jitter)``: factors [b, q, q] of ``A + diag(jitter_b)`` and the jitter added [b].

    Raises:
        ValueError: if even the largest jitter does not make a matrix positive definite.
    """
    b, q, _ = A.shape
    jitter = torch.zeros(b, dtype=A.dtype, device=A.device)
    diag = A.diagonal(dim1=-2, dim2=-1)
    ref_max = diag.max(-1).values if scale is None else scale
    scale = (diag.mean(-1) if scale is None else scale).clamp_min(torch.finfo(A.dtype).tiny)
    rel = 0.0
    eye = torch.eye(q, dtype=A.dtype, device=A.device)
    while True:
        L, info = torch.linalg.cholesky_ex(A + jitter[:, None, None] * eye)
        piv = L.diagonal(dim1=-2, dim2=-1)
        ok = (info == 0) & (piv.min(-1).values > 1e-7 * ref_max.clamp_min(0).sqrt())
        if bool(ok.all()):
            return L, jitter
        rel = 1e-10 if rel == 0.0 else rel * 10.0
        if rel > max_rel_jitter:
            raise ValueError(
                f"{what} is not positive definite even with jitter {max_rel_jitter:g} x mean diagonal "
                f"(outputs {(~ok).nonzero().flatten().tolist()}); check for duplicated inputs with "
                "zero noise or non-finite hyperparameters"
            )
        jitter = torch.where(ok, jitter, rel * scale)
        warnings.warn(
            f"{what} is near-singular for outputs {(~ok).nonzero().flatten().tolist()}: "
            f"adding jitter {rel:g} x mean diagonal",
            RuntimeWarning,
            stacklevel=3,
        )


class GPDynamicsModel(TensorDictModuleBase):
    """Independent exact GPs per state dimension on the normalised state delta (f̂_n = μ_n).

    A :class:`tensordict.nn.TensorDictModuleBase`: reads ``in_keys`` (``observation`` [..., ds],
    ``action`` [..., da]) and writes ``out_keys``: the predicted next state μ_n mapped back to state
    units (``("next", "observation")``) and the posterior std σ_n per output in state units
    (``("next", "observation_std")``). It composes as the ``dynamics`` of
    :class:`torchrl.modules.WorldModel` (see :func:`torchrl_dr.models.gp_world_model`).

    Everything it holds is a buffer: the normalisation boxes and hyperparameters (saved in the
    state dict) and the data X, Y, the Cholesky factor L and its jitter (saved through
    :meth:`get_extra_state`, trimmed to the n points held), so ``model.to(device)`` moves the whole
    posterior. The linear algebra is float64: move it between devices, do not cast its dtype.

    Args:
        state_low: lower bounds of the state box [ds] (used to normalise to [-1, 1]).
        state_high: upper bounds of the state box [ds].
        action_low: lower bounds of the action box [da].
        action_high: upper bounds of the action box [da].
        angle_dims: state indices that are angles in [-π, π] (unwrapped in deltas, wrapped back).
        lengthscales: ARD length-scales ℓ [ds, ds + da] (or broadcastable); default all ones.
        signal_std: kernel amplitudes α [ds] (k = α² exp(...)); default ones.
        noise_std: observation-noise std √λ in normalised delta units, scalar or [ds]; paper 0.01.
        in_keys: (observation key, action key).
        out_keys: (next-state key, next-state-std key).
        compute_std: whether :meth:`forward` also computes σ_n (costs O(n²) per point; the mean
            alone is O(n)).
        max_rel_jitter: largest relative jitter tried on near-singular kernel matrices.

    Example:
        >>> model = GPDynamicsModel([-3.2, -8.0], [3.2, 8.0], [-2.0], [2.0], angle_dims=(0,))
        >>> s, a = torch.zeros(5, 2), torch.zeros(5, 1)
        >>> model.add_transitions(s, a, s + 0.01)
        >>> mean, std = model.predict(s, a)
    """

    def __init__(
        self,
        state_low: Sequence[float] | torch.Tensor,
        state_high: Sequence[float] | torch.Tensor,
        action_low: Sequence[float] | torch.Tensor,
        action_high: Sequence[float] | torch.Tensor,
        angle_dims: Sequence[int] = (),
        lengthscales: Sequence | torch.Tensor | None = None,
        signal_std: Sequence[float] | torch.Tensor | float | None = None,
        noise_std: Sequence[float] | torch.Tensor | float = 0.01,
        in_keys: Sequence[NestedKey] = ("observation", "action"),
        out_keys: Sequence[NestedKey] = (("next", "observation"), ("next", "observation_std")),
        compute_std: bool = True,
        max_rel_jitter: float = 1e-2,
    ) -> None:
        super().__init__()
        s_low = torch.as_tensor(state_low, dtype=_DTYPE).flatten()
        ds = s_low.numel()
        a_low = torch.as_tensor(action_low, dtype=_DTYPE).flatten()
        da = a_low.numel()
        if ds == 0 or da == 0:
            raise ValueError(f"state and action bounds must be non-empty, got ds={ds}, da={da}")
        s_low = _as_vector(s_low, ds, "state_low")
        s_high = _as_vector(state_high, ds, "state_high")
        a_low = _as_vector(a_low, da, "action_low")
        a_high = _as_vector(action_high, da, "action_high")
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
        self.max_rel_jitter = max_rel_jitter
        self.register_buffer("state_low", s_low)
        self.register_buffer("state_high", s_high)
        self.register_buffer("action_low", a_low)
        self.register_buffer("action_high", a_high)
        mask = torch.zeros(ds, dtype=torch.bool)
        mask[list(angle_dims)] = True
        self.register_buffer("angle_mask", mask)
        self.register_buffer("lengthscales", torch.ones(ds, ds + da, dtype=_DTYPE))
        self.register_buffer("signal_std", torch.ones(ds, dtype=_DTYPE))
        self.register_buffer("noise_std", torch.full((ds,), 0.01, dtype=_DTYPE))
        # data buffers with spare capacity: non-persistent buffers (moved by .to(device); saved,
        # trimmed to the n points held, via get_extra_state)
        self._n = 0
        self._n_pending = 0
        self.register_buffer("_x", torch.zeros(0, ds + da, dtype=_DTYPE), persistent=False)
        self.register_buffer("_y", torch.zeros(0, ds, dtype=_DTYPE), persistent=False)
        self.register_buffer("_L", torch.zeros(ds, 0, 0, dtype=_DTYPE), persistent=False)
        self.register_buffer("_jitter", torch.zeros(ds, 0, dtype=_DTYPE), persistent=False)
        self._weights: torch.Tensor | None = None
        self.set_hyperparameters(
            lengthscales if lengthscales is not None else torch.ones(ds, ds + da),
            signal_std if signal_std is not None else 1.0,
            noise_std,
        )

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_simulator(cls, sim: Simulator, hyperparams: str | dict | None = None, **kwargs) -> "GPDynamicsModel":
        """Builds a model normalised with a simulator's ``state_bounds``, ``action_bounds``, ``angle_dims``.

        Args:
            sim: a simulator following the contract in docs/CONTRACTS.md.
            hyperparams: a registered system (:data:`torchrl_dr.registry.SYSTEMS`: "pendulum",
                "cartpole", "reacher"; its GP hyperparameters), a dict with ``lengthscales``/``signal_std``/``noise_std``, or
                None: the simulator's ``name`` attribute is looked up, else unit hyperparameters.
            **kwargs: further constructor arguments (override ``hyperparams`` entries).

        Returns:
            An empty :class:`GPDynamicsModel`.
        """
        from torchrl_dr.registry import SYSTEMS

        if hyperparams is None:
            hyperparams = getattr(sim, "name", None)
            hp = SYSTEMS[hyperparams].gp_hyperparams if hyperparams in SYSTEMS else {}
        elif isinstance(hyperparams, str):
            if hyperparams not in SYSTEMS:
                raise ValueError(f"unknown hyperparams {hyperparams!r}, expected one of {sorted(SYSTEMS)}")
            hp = SYSTEMS[hyperparams].gp_hyperparams
        else:
            hp = dict(hyperparams)
        hp.update(kwargs)
        s_low, s_high = sim.state_bounds
        a_low, a_high = sim.action_bounds
        return cls(s_low, s_high, a_low, a_high, angle_dims=tuple(sim.angle_dims), **hp)

    def set_hyperparameters(
        self,
        lengthscales: Sequence | torch.Tensor,
        signal_std: Sequence[float] | torch.Tensor | float,
        noise_std: Sequence[float] | torch.Tensor | float,
    ) -> None:
        """Sets ℓ, α, √λ and refactors the kernel matrices of the data held (if any).

        Args:
            lengthscales: ARD length-scales ℓ, broadcastable to [ds, ds + da], > 0.
            signal_std: amplitudes α, scalar or [ds], > 0.
            noise_std: noise std √λ, scalar or [ds], >= 0.
        """
        ls = torch.as_tensor(lengthscales, dtype=_DTYPE)
        try:
            ls = ls.expand(self.output_dim, self.input_dim).clone()
        except RuntimeError:
            raise ValueError(
                f"lengthscales must broadcast to [{self.output_dim}, {self.input_dim}], got {tuple(ls.shape)}"
            ) from None
        alpha = _as_vector(signal_std, self.output_dim, "signal_std")
        noise = _as_vector(noise_std, self.output_dim, "noise_std")
        _check_finite(ls, "lengthscales")
        if not bool((ls > 0).all()) or not bool((alpha > 0).all()) or not bool((noise >= 0).all()):
            raise ValueError(
                "expected lengthscales > 0, signal_std > 0, noise_std >= 0, got "
                f"min lengthscale {ls.min().item():g}, min signal_std {alpha.min().item():g}, "
                f"min noise_std {noise.min().item():g}"
            )
        self.lengthscales.copy_(ls)
        self.signal_std.copy_(alpha)
        self.noise_std.copy_(noise)
        if self._n > 0:
            self._refactor(self._x[: self._n].clone(), self._y[: self._n].clone(), self._n_pending)

    # ------------------------------------------------------------------ normalisation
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
        self._check_dim(state, self.state_dim, "state")
        self._check_dim(action, self.action_dim, "action")
        _check_finite(state, "state")
        _check_finite(action, "action")
        s = 2 * (state.to(_DTYPE) - self.state_low) / (self.state_high - self.state_low) - 1
        a = 2 * (action.to(_DTYPE) - self.action_low) / (self.action_high - self.action_low) - 1
        lead = torch.broadcast_shapes(s.shape[:-1], a.shape[:-1])
        return torch.cat([s.expand(*lead, self.state_dim), a.expand(*lead, self.action_dim)], -1)

    def denormalize_input(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inverse of :meth:`normalize_input`.

        Args:
            x: normalised inputs [..., ds + da].

        Returns:
            ``(state, action)`` in float64.
        """
        self._check_dim(x, self.input_dim, "x")
        x = x.to(_DTYPE)
        s = (x[..., : self.state_dim] + 1) / 2 * (self.state_high - self.state_low) + self.state_low
        a = (x[..., self.state_dim :] + 1) / 2 * (self.action_high - self.action_low) + self.action_low
        return s, a

    def normalize_delta(self, state: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """Normalised state change y = 2·(s' - s) / (high - low), angle deltas unwrapped first.

        Args:
            state: [..., ds].
            next_state: [..., ds].

        Returns:
            y [..., ds] float64.
        """
        self._check_dim(state, self.state_dim, "state")
        self._check_dim(next_state, self.state_dim, "next_state")
        delta = next_state.to(_DTYPE) - state.to(_DTYPE)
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
        nxt = state.to(_DTYPE) + y.to(_DTYPE) * (self.state_high - self.state_low) / 2
        return torch.where(self.angle_mask, wrap_angle(nxt), nxt)

    @staticmethod
    def _check_dim(t: torch.Tensor, dim: int, name: str) -> None:
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"{name} must be a tensor, got {type(t).__name__}")
        if t.ndim == 0 or t.shape[-1] != dim:
            raise ValueError(f"{name} must have trailing dim {dim}, got shape {tuple(t.shape)}")

    # ------------------------------------------------------------------ kernel
    @property
    def noise_var(self) -> torch.Tensor:
        """λ per output [do]."""
        return self.noise_std**2

    def kernel(self, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        """ARD squared-exponential kernel per output, k_l(x, x') = α_l² exp(-½ Σ_j ((x_j - x'_j)/ℓ_lj)²).

        Args:
            x1: normalised inputs [n1, di].
            x2: normalised inputs [n2, di].

        Returns:
            Gram matrices [do, n1, n2] float64.
        """
        return self.kernel_scaled(self.scale_inputs(x1), self.scale_inputs(x2))

    def scale_inputs(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inputs divided by each output's length-scales, and their squared norms (kernel cache).

        Args:
            x: normalised inputs [n, di].

        Returns:
            ``(x / ℓ_l [do, n, di], ‖x / ℓ_l‖² [do, n])``.
        """
        a = x.to(_DTYPE)[None] / self.lengthscales[:, None, :]
        return a, (a * a).sum(-1)

    def kernel_scaled(
        self, scaled1: tuple[torch.Tensor, torch.Tensor], scaled2: tuple[torch.Tensor, torch.Tensor]
    ) -> torch.Tensor:
        """:meth:`kernel` from two outputs of :meth:`scale_inputs` (lets callers cache a fixed set).

        Returns:
            Gram matrices [do, n1, n2].
        """
        (a, a2), (b, b2) = scaled1, scaled2
        log_a2 = (2 * torch.log(self.signal_std))[:, None, None]
        # log k = log α² - ½‖a - b‖² = log α² - ½‖a‖² - ½‖b‖² + a·b, capped at log α² (‖a - b‖² >= 0)
        if torch.is_grad_enabled() and (a.requires_grad or b.requires_grad):
            sq = a2[:, :, None] + b2[:, None, :] - 2 * a @ b.mT
            return torch.exp(log_a2 - 0.5 * sq.clamp_min(0))
        out = torch.baddbmm(log_a2 - 0.5 * a2[:, :, None], a, b.mT)  # in place below: 4 passes
        out.add_(b2[:, None, :], alpha=-0.5)
        return out.clamp_max_(log_a2).exp_()

    # ------------------------------------------------------------------ data
    @property
    def num_train(self) -> int:
        """n: number of inputs held (including pending ones)."""
        return self._n

    @property
    def num_pending(self) -> int:
        """Number of trailing inputs whose targets are not set yet."""
        return self._n_pending

    @property
    def train_inputs(self) -> torch.Tensor:
        """Normalised inputs X [n, di] (a view)."""
        return self._x[: self._n]

    @property
    def train_targets(self) -> torch.Tensor:
        """Normalised delta targets Y [n, do] (a view; pending rows are NaN)."""
        return self._y[: self._n]

    @property
    def cholesky(self) -> torch.Tensor:
        """Cholesky factors L of K + λI (+ jitter) [do, n, n] (a strided view, do not modify)."""
        return self._L[:, : self._n, : self._n]

    def reserve(self, capacity: int) -> None:
        """Pre-allocates room for ``capacity`` inputs so that adds do not reallocate.

        Args:
            capacity: total number of inputs to hold.
        """
        cap = self._x.shape[0]
        if capacity <= cap:
            return
        n = self._n
        dev = self._x.device
        x = torch.zeros(capacity, self.input_dim, dtype=_DTYPE, device=dev)
        y = torch.full((capacity, self.output_dim), float("nan"), dtype=_DTYPE, device=dev)
        L = torch.zeros(self.output_dim, capacity, capacity, dtype=_DTYPE, device=dev)
        j = torch.zeros(self.output_dim, capacity, dtype=_DTYPE, device=dev)
        x[:n], y[:n], L[:, :n, :n], j[:, :n] = self._x[:n], self._y[:n], self._L[:, :n, :n], self._jitter[:, :n]
        self._x, self._y, self._L, self._jitter = x, y, L, j

    def _grow(self, extra: int) -> None:
        need = self._n + extra
        if need > self._x.shape[0]:
            self.reserve(max(need, int(1.5 * self._x.shape[0]), 16))

    def _check_xy(self, x: torch.Tensor, y: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        self._check_dim(x, self.input_dim, "x")
        x = x.to(self._x.device, _DTYPE).reshape(-1, self.input_dim)
        _check_finite(x, "training inputs")
        if y is not None:
            self._check_dim(y, self.output_dim, "y")
            y = y.to(self._x.device, _DTYPE).reshape(-1, self.output_dim)
            if y.shape[0] != x.shape[0]:
                raise ValueError(f"x and y must hold as many points, got {x.shape[0]} and {y.shape[0]}")
            _check_finite(y, "training targets")
        return x, y

    def set_data(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """Replaces the data with (X, Y) and factorises from scratch (a full refit).

        Args:
            x: normalised inputs [n, di].
            y: normalised delta targets [n, do].

        Raises:
            ValueError: on non-finite data or mismatched shapes.
        """
        x, y = self._check_xy(x, y)
        self._refactor(x, y, 0)

    def _refactor(self, x: torch.Tensor, y: torch.Tensor, n_pending: int) -> None:
        n = x.shape[0]
        self._n, self._n_pending = 0, 0
        self.reserve(n)
        K = self.kernel(x, x) + torch.diag_embed(self.noise_var[:, None].expand(-1, n))
        L, jit = cholesky_with_jitter(K, self.max_rel_jitter, "GP kernel matrix K + λI")
        self._x[:n], self._y[:n] = x, y
        self._L[:, :n, :n] = L
        self._jitter[:, :n] = jit[:, None]
        self._n, self._n_pending = n, n_pending
        self._weights = None

    def add_data(
        self,
        x: torch.Tensor,
        y: torch.Tensor | None = None,
        cross_rows: torch.Tensor | None = None,
        cross_outputs: torch.Tensor | None = None,
    ) -> None:
        """Appends q points by an incremental block Cholesky update (no refit).

        With L the current factor, the new rows are ``[L21, L22]`` where L21 = (L^{-1} k(X, x_new))ᵀ
        and L22 = chol(k(x_new, x_new) + λI - L21 L21ᵀ): O(q·n²) per output, not O(n³).

        Args:
            x: normalised inputs [q, di].
            y: normalised delta targets [q, do], or None to add *pending* inputs whose targets are
                set later by :meth:`set_pending_targets` (the variance is usable meanwhile).
            cross_rows: optional precomputed L21 [do, q, n] (e.g. columns of MVR's V = L^{-1}k(X, C));
                computed by a triangular solve when None.
            cross_outputs: indices of the outputs ``cross_rows`` holds (then [len, q, n]); the other
                outputs' rows are computed by a triangular solve. None: all outputs.

        Raises:
            ValueError: on non-finite data, wrong shapes, or targets given while others are pending.
        """
        x, y = self._check_xy(x, y)
        if y is not None and self._n_pending:
            raise ValueError(f"{self._n_pending} pending targets must be set before adding data with targets")
        q, n = x.shape[0], self._n
        if q == 0:
            return
        do = self.output_dim
        given = torch.arange(do) if cross_outputs is None else torch.as_tensor(cross_outputs).flatten()
        if cross_rows is None or n == 0:
            given = given[:0]
        else:
            cross_rows = cross_rows.to(_DTYPE)
            if cross_rows.shape != (len(given), q, n):
                raise ValueError(f"cross_rows must have shape {(len(given), q, n)}, got {tuple(cross_rows.shape)}")
            _check_finite(cross_rows, "cross_rows")
        dev = self._x.device
        given = given.to(dev)
        cross = torch.empty(do, q, n, dtype=_DTYPE, device=dev)
        if len(given):
            cross[given] = cross_rows.to(dev)
        missing = torch.ones(do, dtype=torch.bool, device=dev)
        missing[given] = False
        if n > 0 and bool(missing.any()):
            rest = torch.nonzero(missing).flatten()
            if len(rest) == do:
                k_xn = self.kernel(self._x[:n], x)  # [do, n, q]
                cross = solve_lower(self._L[:, :n, :n], k_xn).mT  # [do, q, n]
            else:
                k_xn = self.kernel(self._x[:n], x)[rest]
                cross[rest] = solve_lower(self._L[rest, :n, :n], k_xn).mT
        Kqq = self.kernel(x, x) + torch.diag_embed(self.noise_var[:, None].expand(-1, q))
        S = Kqq - cross @ cross.mT
        L22, jit = cholesky_with_jitter(
            S, self.max_rel_jitter, "GP Schur complement of the new points", scale=Kqq.diagonal(dim1=-2, dim2=-1).mean(-1)
        )
        self._grow(q)
        self._x[n : n + q] = x
        self._y[n : n + q] = y if y is not None else float("nan")
        self._L[:, n : n + q, :n] = cross
        self._L[:, n : n + q, n : n + q] = L22
        self._jitter[:, n : n + q] = jit[:, None]
        self._n = n + q
        if y is None:
            self._n_pending += q
        self._weights = None

    def set_pending_targets(self, y: torch.Tensor) -> None:
        """Sets the targets of all pending inputs (in the order they were added).

        Args:
            y: normalised delta targets [num_pending, do].
        """
        self._check_dim(y, self.output_dim, "y")
        y = y.to(_DTYPE).reshape(-1, self.output_dim)
        if y.shape[0] != self._n_pending:
            raise ValueError(f"expected targets for {self._n_pending} pending inputs, got {y.shape[0]}")
        _check_finite(y, "training targets")
        self._y[self._n - self._n_pending : self._n] = y
        self._n_pending = 0
        self._weights = None

    def add_transitions(
        self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor, incremental: bool = True
    ) -> None:
        """Adds transitions (s, a, s') given in simulator units.

        Args:
            state: [..., ds].
            action: [..., da].
            next_state: [..., ds].
            incremental: block Cholesky update (True) or full refit on all data (False).
        """
        x = self.normalize_input(state, action).reshape(-1, self.input_dim)
        y = self.normalize_delta(state, next_state).reshape(-1, self.output_dim)
        if incremental:
            self.add_data(x, y)
        else:
            self.set_data(torch.cat([self.train_inputs, x]), torch.cat([self.train_targets, y]))

    def fit(self, data: TensorDictBase, incremental: bool = False) -> "GPDynamicsModel":
        """Adds the transitions of a TensorDict (keys ``observation``, ``action``, ``("next", "observation")``).

        Args:
            data: transitions, any batch shape.
            incremental: see :meth:`add_transitions`.

        Returns:
            self.
        """
        obs_key, act_key = self.in_keys
        self.add_transitions(data.get(obs_key), data.get(act_key), data.get(("next", obs_key)), incremental)
        return self

    # ------------------------------------------------------------------ posterior
    def _mean_weights(self) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor], torch.Tensor]:
        """(K + λI)^{-1} y [do, n], the scaled training inputs, and c = log α² - ½‖a‖² [do, n].

        Cached until the data or hyperparameters change: w_l = (K_l + λI)^{-1} y_l (contiguous),
        the scaled training inputs a_i = x_i / ℓ_l [do, n, di] with their squared norms, and c, so
        that the mean path needs one ``addmm`` + ``exp`` + ``mv`` per tile. The mean path's
        transposed inputs and output groups are cached beside (:meth:`_mean_tiles`).
        """
        if self._n_pending:
            raise RuntimeError(f"{self._n_pending} inputs have pending targets: the posterior mean is undefined")
        if self._weights is None:
            n = self._n
            L = self._L[:, :n, :n]
            z = solve_lower(L, self._y[:n].mT[:, :, None])
            w = solve_upper_t(L, z)[..., 0].contiguous()  # [do, n]
            a, a2 = self.scale_inputs(self._x[:n])
            c = (2 * torch.log(self.signal_std))[:, None] - 0.5 * a2  # [do, n]
            self._weights = (w, (a.contiguous(), a2), c.contiguous())
            self._tiles = None
        return self._weights

    def _mean_tiles(self) -> tuple[torch.Tensor, list[list[int]]]:
        """Aᵀ [do, di, n] (contiguous) and the groups of outputs with identical ℓ_l and α_l.

        Outputs of one group have the same kernel k_l, hence the same exp tile: it is computed once
        and contracted with each output's w_l (Reacher's two target outputs share one).
        """
        w, (a, _), _ = self._mean_weights()
        if getattr(self, "_tiles", None) is None:
            groups: list[list[int]] = []
            for l in range(self.output_dim):
                for g in groups:
                    m = g[0]
                    if torch.equal(self.lengthscales[l], self.lengthscales[m]) and bool(self.signal_std[l] == self.signal_std[m]):
                        g.append(l)
                        break
                else:
                    groups.append([l])
            self._tiles = (a.mT.contiguous(), groups)
        return self._tiles

    def _posterior_mean_tiled(
        self, scaled: tuple[torch.Tensor, torch.Tensor], tile: int | None = None
    ) -> torch.Tensor:
        """Posterior mean μ_n(x, l) [b, do] (float64, no autograd) by cache-sized tiles.

        k_l(x_i, x) = exp(c_li + a_i·b) · e^{-½‖b‖²} with b = x / ℓ_l: per output and per tile of
        ``tile`` query points one ``addmm`` writes c + B Aᵀ [tile, n] into a reused buffer, ``exp_``
        runs in place and one ``mv`` with w_l contracts it (outputs with identical ℓ and α share
        the tile, :meth:`_mean_tiles`), so the [tile, n] block stays in the L2
        cache (the untiled [do, n, b] block of a 1024 batch at n = 2000 is 131 MB). The exponent is
        at most log α² + ½‖b‖², so the caller guarantees ``max(log α², 0) + ½‖b‖² < 700`` (no
        overflow, no denormal e^{-½‖b‖²}). Same float64 numbers as the direct kernel up to rounding
        (~1e-12 relative on Reacher, tests/test_gp.py).

        Args:
            scaled: :meth:`scale_inputs` of the normalised query inputs, (b [do, b, di], ‖b‖² [do, b]).
            tile: query points per tile (default: about 1 MB of kernel entries, 16..512 points).

        Returns:
            μ_n [b, do] float64.
        """
        w, _, c = self._mean_weights()
        a_t, groups = self._mean_tiles()
        b, b2 = scaled
        n, bsz = self._n, b.shape[1]
        tile = tile or max(16, min(512, (1 << 17) // max(n, 1)))
        out = torch.empty(self.output_dim, bsz, dtype=_DTYPE)
        buf = torch.empty(min(tile, bsz), n, dtype=_DTYPE)
        for group in groups:
            l = group[0]
            for s in range(0, bsz, tile):
                bl = b[l, s : s + tile]
                e = torch.addmm(c[l], bl, a_t[l], out=buf[: bl.shape[0]]).exp_()
                for m in group:
                    torch.mv(e, w[m], out=out[m, s : s + tile])
        return (out * torch.exp(-0.5 * b2)).mT

    def posterior(
        self, x: torch.Tensor, return_var: bool = True, chunk: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Posterior mean μ_n(x, l) and variance σ²_n(x, l) of the normalised delta (latent f, no noise).

        Args:
            x: normalised inputs [..., di].
            return_var: whether to compute the variance (O(n²) per point instead of O(n)). Without
                it (and without autograd through ``x``) the mean comes from the tiled float64 path
                :meth:`_posterior_mean_tiled` (same numbers up to rounding, ~3x faster at n = 2000).
            chunk: points per chunk of the direct path (default: about 4M kernel entries per chunk).

        Returns:
            ``(mean, var)`` each [..., do] float64 (``var`` None when not requested). With no data
            the prior: mean 0, var α².
        """
        self._check_dim(x, self.input_dim, "x")
        lead = x.shape[:-1]
        xf = x.to(_DTYPE).reshape(-1, self.input_dim)
        n = self._n
        means, vars_ = [], []
        chunk = chunk or max(64, (1 << 22) // max(1, self.output_dim * n))
        if n > 0:
            w, train_scaled, _ = self._mean_weights()
            if not return_var and not (torch.is_grad_enabled() and xf.requires_grad) and xf.shape[0] > 0:
                scaled = self.scale_inputs(xf)
                headroom = (2 * torch.log(self.signal_std)).clamp_min(0) + 0.5 * scaled[1].max(-1).values
                if bool(headroom.max() < 700):
                    return self._posterior_mean_tiled(scaled).reshape(*lead, self.output_dim), None
        for s in range(0, max(xf.shape[0], 1), chunk):
            xc = xf[s : s + chunk]
            if xc.shape[0] == 0:
                break
            prior_var = (self.signal_std**2)[None].expand(xc.shape[0], -1)
            if n == 0:
                means.append(torch.zeros_like(prior_var))
                vars_.append(prior_var.clone())
                continue
            b, b2 = self.scale_inputs(xc)
            k = self.kernel_scaled(train_scaled, (b, b2))  # [do, n, b]
            means.append((w[:, None, :] @ k)[:, 0].mT)
            if return_var:
                v = solve_lower(self._L[:, :n, :n], k)
                # clamp_min(0): guards only tiny negative rounding of α² - ‖v‖² at training points
                vars_.append((prior_var - (v * v).sum(-2).mT).clamp_min(0))
        if not means:
            empty = torch.zeros(*lead, self.output_dim, dtype=_DTYPE, device=x.device)
            return empty, (empty.clone() if return_var else None)
        mean = torch.cat(means).reshape(*lead, self.output_dim)
        var = torch.cat(vars_).reshape(*lead, self.output_dim) if return_var else None
        return mean, var

    def posterior_var(self, x: torch.Tensor) -> torch.Tensor:
        """Posterior variance σ²_n(x, l) only; valid with pending inputs (it ignores the targets).

        Differentiable in ``x`` (used for MVR's gradient refinement).

        Args:
            x: normalised inputs [b, di].

        Returns:
            σ²_n [b, do] float64.
        """
        self._check_dim(x, self.input_dim, "x")
        prior = (self.signal_std**2)[None].expand(x.shape[0], -1)
        n = self._n
        if n == 0:
            return prior.clone()
        v = solve_lower(self._L[:, :n, :n], self.kernel(self._x[:n], x))
        return prior - (v * v).sum(-2).mT

    def predict(
        self, state: torch.Tensor, action: torch.Tensor, return_std: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Predicted next state μ_n mapped to state units, and the posterior std σ_n in state units.

        Args:
            state: [..., ds].
            action: [..., da] (broadcast against ``state``'s leading dims).
            return_std: whether to compute σ_n.

        Returns:
            ``(next_state, std)`` in ``state``'s dtype, each [..., ds] (std None if not requested).
        """
        x = self.normalize_input(state, action)
        mean, var = self.posterior(x, return_var=return_std)
        lead = x.shape[:-1]
        s = state.to(_DTYPE).expand(*lead, self.state_dim)
        nxt = self.denormalize_delta(s, mean).to(state.dtype)
        std = None
        if return_std:
            std = (var.sqrt() * (self.state_high - self.state_low) / 2).to(state.dtype)
        return nxt, std

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes μ_n(s, a) (next state) and σ_n(s, a) (if ``compute_std``) into ``tensordict``.

        Args:
            tensordict: holds ``in_keys`` (observation [..., ds], action [..., da]).

        Returns:
            the same TensorDict with ``out_keys`` written.
        """
        obs = tensordict.get(self.in_keys[0])
        act = tensordict.get(self.in_keys[1])
        nxt, std = self.predict(obs, act, return_std=self.compute_std)
        tensordict.set(self.out_keys[0], nxt)
        if std is not None:
            tensordict.set(self.out_keys[1], std)
        return tensordict

    def _apply(self, fn, recurse: bool = True):
        """``nn.Module._apply`` (``.to``, ``.cuda``, ``.cpu``) that also drops the cached weights."""
        out = super()._apply(fn, recurse)
        self._weights = None
        if self.lengthscales.dtype != _DTYPE or self._L.dtype != _DTYPE:
            raise TypeError(f"GPDynamicsModel works in {_DTYPE}; a dtype cast to {self._L.dtype} is not supported "
                            "(move it with .to(device) only)")
        return out

    # ------------------------------------------------------------------ state dict
    def get_extra_state(self) -> dict:
        """The data X, Y, the Cholesky factor L, its jitter and the pending count (for ``state_dict``)."""
        n = self._n
        return {
            "n_pending": torch.tensor(self._n_pending),
            "x": self._x[:n].clone(),
            "y": self._y[:n].clone(),
            "L": self._L[:, :n, :n].clone(),
            "jitter": self._jitter[:, :n].clone(),
        }

    def set_extra_state(self, state: dict) -> None:
        """Restores the data and Cholesky factor saved by :meth:`get_extra_state` (after the buffers).

        Raises:
            ValueError: missing entries, wrong shapes, NaN/inf data or hyperparameters, a pending
                count outside [0, n], or a factor with a non-positive diagonal.
        """
        keys = ("n_pending", "x", "y", "L", "jitter")
        if not isinstance(state, dict) or any(k not in state for k in keys):
            got = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"GP extra state must be a dict with entries {list(keys)}, got {got}")
        # buffers are loaded before the extra state; same ranges as set_hyperparameters
        for name, low_ok in (("lengthscales", False), ("signal_std", False), ("noise_std", True)):
            value = getattr(self, name)
            bad = (value < 0) if low_ok else (value <= 0)
            if not torch.isfinite(value).all() or bool(bad.any()):
                raise ValueError(f"loaded {name} must be finite and {'>=' if low_ok else '>'} 0, got {value.tolist()}")
        x, y, L, jit = state["x"], state["y"], state["L"], state["jitter"]
        if not all(isinstance(t, torch.Tensor) for t in (x, y, L, jit)) or x.ndim != 2:
            raise ValueError("GP extra state entries x, y, L, jitter must be tensors, x of shape [n, ds + da]")
        n, do = x.shape[0], self.output_dim
        expected = {"x": (n, self.input_dim), "y": (n, do), "L": (do, n, n), "jitter": (do, n)}
        for name, t in (("x", x), ("y", y), ("L", L), ("jitter", jit)):
            if tuple(t.shape) != expected[name]:
                raise ValueError(f"GP state {name} has shape {tuple(t.shape)}, expected {expected[name]}")
        n_pending = int(state["n_pending"])
        if not 0 <= n_pending <= n:
            raise ValueError(f"GP state n_pending must lie in [0, {n}], got {n_pending}")
        _check_finite(x, "GP state x")
        _check_finite(y[: n - n_pending], "GP state y")
        _check_finite(L, "GP state L")
        if n and bool((L.diagonal(dim1=-2, dim2=-1) <= 0).any()):
            raise ValueError("GP state L must be a Cholesky factor with a positive diagonal")
        self._n, self._n_pending = 0, 0
        self.reserve(n)
        self._x[:n], self._y[:n], self._L[:, :n, :n], self._jitter[:, :n] = x, y, L, jit
        self._n, self._n_pending = n, n_pending
        self._weights = None

    # ------------------------------------------------------------------ ML-II
    def fit_hyperparameters(
        self,
        x: torch.Tensor | None = None,
        y: torch.Tensor | None = None,
        iterations: int = 200,
        lr: float = 0.05,
        fix_noise: bool = True,
        init_from_current: bool = True,
    ) -> dict[str, torch.Tensor]:
        """Fits ℓ and α (and √λ unless ``fix_noise``) by maximising the marginal likelihood with gpytorch.

        Args:
            x: normalised inputs [n, di] (default: the data held).
            y: normalised targets [n, do] (default: the data held).
            iterations: Adam steps.
            lr: Adam learning rate.
            fix_noise: keep √λ fixed at the current ``noise_std``.
            init_from_current: start from the current hyperparameters (else from ones).

        Returns:
            dict with ``lengthscales``, ``signal_std``, ``noise_std`` and the final ``mll``; the model
            is updated with them (and refactored).
        """
        from torchrl_dr.models.gp_fit import fit_exact_gp_hyperparameters

        if x is None or y is None:
            if self._n_pending:
                raise ValueError("cannot fit hyperparameters while targets are pending")
            x, y = self.train_inputs.clone(), self.train_targets.clone()
        x, y = self._check_xy(x, y)
        out = fit_exact_gp_hyperparameters(
            x,
            y,
            lengthscales=self.lengthscales if init_from_current else None,
            signal_std=self.signal_std if init_from_current else None,
            noise_std=self.noise_std,
            fix_noise=fix_noise,
            iterations=iterations,
            lr=lr,
        )
        self.set_hyperparameters(out["lengthscales"], out["signal_std"], out["noise_std"])
        return out
