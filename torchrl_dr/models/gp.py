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
does not depend on the targets, which is what MVR's batch mode uses. The incremental-variance
methods (:meth:`GPDynamicsModel.whitened_cross_covariance`, :meth:`~GPDynamicsModel.cholesky_row`,
:meth:`~GPDynamicsModel.cholesky_pivot`, :meth:`~GPDynamicsModel.whitened_row_update`) are the
public face MVR uses instead of the factor itself.

Layout: the triangular solves and the jittered Cholesky live in :mod:`torchrl_dr.models.linalg`,
the box / delta / angle mapping and the TensorDict forward in :mod:`torchrl_dr.models.transition`
(:class:`~torchrl_dr.models.transition.DeltaTransitionModel`, a base class), holding and adding
the data in :mod:`torchrl_dr.models.gp_data` (:class:`~torchrl_dr.models.gp_data.GPData`) and the
incremental-variance API in :mod:`torchrl_dr.models.gp_variance`; this module holds the kernel,
the posterior, the state dict and the ML-II fit of the exact GP itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from tensordict.utils import NestedKey

from torchrl_dr.envs.model_interface import GaussianDeltaModel
from torchrl_dr.models.gp_data import GPData
from torchrl_dr.models.gp_variance import GPIncrementalVariance
from torchrl_dr.models.linalg import cholesky_with_jitter, solve_lower, solve_upper_t  # noqa: F401 (old import path of cholesky_with_jitter)
from torchrl_dr.models.transition import DTYPE as _DTYPE
from torchrl_dr.models.transition import DeltaTransitionModel
from torchrl_dr.models.transition import as_vector as _as_vector
from torchrl_dr.models.transition import check_device as _check_device
from torchrl_dr.models.transition import check_finite as _check_finite

if TYPE_CHECKING:
    from torchrl_dr.envs.simulator import Simulator

__all__ = ["GPDynamicsModel", "MEAN_KERNELS"]

#: the evaluations of the mean-only path (``GPDynamicsModel.mean_kernel``); the first is the default
MEAN_KERNELS = ("tiled", "native")


class GPDynamicsModel(GPData, GPIncrementalVariance, DeltaTransitionModel, GaussianDeltaModel):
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
    Inputs (states, actions, normalised points, targets) must be on the model's :attr:`device`;
    save a model moved back with ``.cpu()`` so its state dict loads on any machine.

    Args:
        state_low, state_high, action_low, action_high, angle_dims: the boxes and angle dims, as for
            :class:`~torchrl_dr.models.transition.DeltaTransitionModel`.
        lengthscales: ARD length-scales ℓ [ds, ds + da] (or broadcastable); default all ones.
        signal_std: kernel amplitudes α [ds] (k = α² exp(...)); default ones.
        noise_std: observation-noise std √λ in normalised delta units, scalar or [ds]; paper 0.01.
        in_keys: (observation key, action key).
        out_keys: (next-state key, next-state-std key).
        compute_std: whether :meth:`forward` also computes σ_n (costs O(n²) per point; the mean
            alone is O(n)).
        max_rel_jitter: largest relative jitter tried on near-singular kernel matrices.
        mean_kernel: how the mean-only path (:meth:`posterior` with ``return_var=False``, the
            learned env in ``mean`` mode) evaluates μ_n: ``tiled`` (torch tiles of addmm + exp + mv,
            any device, the default) or ``native`` (the fused float64 C kernel of
            :mod:`torchrl_dr.models.gp_mean_native`, CPU only, 2.3x faster on Reacher at 1 thread; it is
            compiled on first use and needs a C compiler). Both agree with the direct kernel to
            float64 rounding (~1e-11 of a target std on Reacher), not bit for bit.

    Example:
        >>> model = GPDynamicsModel([-3.2, -8.0], [3.2, 8.0], [-2.0], [2.0], angle_dims=(0,))
        >>> s, a = torch.zeros(5, 2), torch.zeros(5, 1)
        >>> model.add_transitions(s, a, s + 0.01)
        >>> mean, std = model.predict(s, a)
    """

    def __init__(
        self,
        state_low: Sequence[float] | torch.Tensor, state_high: Sequence[float] | torch.Tensor,
        action_low: Sequence[float] | torch.Tensor, action_high: Sequence[float] | torch.Tensor,
        angle_dims: Sequence[int] = (),
        lengthscales: Sequence | torch.Tensor | None = None,
        signal_std: Sequence[float] | torch.Tensor | float | None = None,
        noise_std: Sequence[float] | torch.Tensor | float = 0.01,
        in_keys: Sequence[NestedKey] = ("observation", "action"),
        out_keys: Sequence[NestedKey] = (("next", "observation"), ("next", "observation_std")),
        compute_std: bool = True,
        max_rel_jitter: float = 1e-2,
        mean_kernel: str = "tiled",
    ) -> None:
        super().__init__(state_low, state_high, action_low, action_high, angle_dims, in_keys, out_keys, compute_std)
        ds, da = self.state_dim, self.action_dim
        self.max_rel_jitter = max_rel_jitter
        self.mean_kernel = mean_kernel
        self._native = None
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

    @property
    def mean_kernel(self) -> str:
        """How the mean-only path evaluates μ_n: ``tiled`` or ``native`` (see the class docstring)."""
        return self._mean_kernel

    @mean_kernel.setter
    def mean_kernel(self, value: str) -> None:
        if value not in MEAN_KERNELS:
            raise ValueError(f"mean_kernel must be one of {list(MEAN_KERNELS)}, got {value!r}")
        self._mean_kernel = value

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
    # normalize_input / denormalize_input / normalize_delta / denormalize_delta, predict and the
    # TensorDict forward are inherited from DeltaTransitionModel (torchrl_dr.models.transition).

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
            self._native = None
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

    def _mean_native(self, x: torch.Tensor) -> torch.Tensor:
        """μ_n(x, l) [b, do] by the fused C kernel (``mean_kernel="native"``); x finite [b, di], CPU."""
        from torchrl_dr.models.gp_mean_native import native_mean_cache, native_posterior_mean

        if self.device.type != "cpu":
            raise ValueError(f"mean_kernel='native' runs on the CPU, but this GP is on {self.device}; "
                             "use mean_kernel='tiled' there")
        w, _, _ = self._mean_weights()
        if self._native is None:
            _, groups = self._mean_tiles()
            self._native = native_mean_cache(self._x[: self._n], self.lengthscales, self.signal_std, w, groups)
        return native_posterior_mean(self._native, x)

    @staticmethod
    def _mean_tile_rows(n: int) -> int:
        """Query points per tile of :meth:`_posterior_mean_tiled`: about 1 MB of kernel entries
        ([tile, n] float64), 16..512 points."""
        return max(16, min(512, (1 << 17) // max(n, 1)))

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
        tile = tile or self._mean_tile_rows(n)
        out = torch.empty(self.output_dim, bsz, dtype=_DTYPE, device=b.device)
        buf = torch.empty(min(tile, bsz), n, dtype=_DTYPE, device=b.device)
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
                :meth:`_posterior_mean_tiled` (same numbers up to rounding, ~3x faster at n = 2000),
                or from the fused C kernel when :attr:`mean_kernel` is ``native``.
            chunk: points per chunk of the direct path (default: about 4M kernel entries per chunk).

        Returns:
            ``(mean, var)`` each [..., do] float64 (``var`` None when not requested). With no data
            the prior: mean 0, var α².
        """
        self._check_dim(x, self.input_dim, "x")
        _check_device(self.device, "GPDynamicsModel.posterior", x=x)
        lead = x.shape[:-1]
        xf = x.to(_DTYPE).reshape(-1, self.input_dim)
        n = self._n
        means, vars_ = [], []
        chunk = chunk or max(64, (1 << 22) // max(1, self.output_dim * n))
        if n > 0:
            w, train_scaled, _ = self._mean_weights()
            mean_only = not return_var and not (torch.is_grad_enabled() and xf.requires_grad) and xf.shape[0] > 0
            # native: finite inputs and 2^y <= α² representable (else the direct path below, which
            # propagates NaN / inf)
            if (mean_only and self._mean_kernel == "native" and bool(torch.isfinite(xf).all())
                    and bool(2 * torch.log2(self.signal_std).max() < 1000)):
                return self._mean_native(xf).reshape(*lead, self.output_dim), None
            if mean_only and self._mean_kernel == "tiled":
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
        _check_device(self.device, "GPDynamicsModel.posterior_var", x=x)
        prior = (self.signal_std**2)[None].expand(x.shape[0], -1)
        n = self._n
        if n == 0:
            return prior.clone()
        v = solve_lower(self._L[:, :n, :n], self.kernel(self._x[:n], x))
        return prior - (v * v).sum(-2).mT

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
        """The data X, Y, the Cholesky factor L, its jitter and the pending count (for ``state_dict``),
        and :attr:`mean_kernel` when it is not the default ``tiled``."""
        n = self._n
        state = {
            "n_pending": torch.tensor(self._n_pending),
            "x": self._x[:n].clone(),
            "y": self._y[:n].clone(),
            "L": self._L[:, :n, :n].clone(),
            "jitter": self._jitter[:, :n].clone(),
        }
        if self._mean_kernel != MEAN_KERNELS[0]:
            state["mean_kernel"] = self._mean_kernel
        return state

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
        self.mean_kernel = state.get("mean_kernel", MEAN_KERNELS[0])  # validated by the setter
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
        dev = self._x.device  # a state read with map_location="cpu" into a model on another device
        self._x[:n], self._y[:n], self._L[:, :n, :n], self._jitter[:, :n] = (t.to(dev) for t in (x, y, L, jit))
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
