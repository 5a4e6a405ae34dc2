"""The incremental-variance API of the exact GP, the public face MVR uses instead of the factor.

:class:`GPIncrementalVariance` is a base of :class:`~torchrl_dr.models.gp.GPDynamicsModel` (it
holds no state of its own: it reads the model's data, factor L and kernel).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchrl_dr.models.linalg import solve_lower
from torchrl_dr.models.transition import DTYPE as _DTYPE
from torchrl_dr.models.transition import check_device as _check_device

__all__ = ["GPIncrementalVariance"]


class GPIncrementalVariance:
    """sigma_n^2 updates one point at a time (a base of ``GPDynamicsModel``)."""

    # ------------------------------------------------------------------ incremental variance (MVR)
    # The posterior variance does not depend on the targets, and adding a point x_new changes the
    # Cholesky factor L of K + λI only by one new row [l, p]: l = L^{-1} k(X, x_new) and
    # p = √(k(x_new, x_new) + λ - ‖l‖²) = √(σ²_n(x_new) + λ). With V = L^{-1} k(X, C) kept for a
    # fixed candidate set C, σ²_n(c) = α² - ‖V[:, c]‖², and x_new adds the row
    # v = (k(x_new, C) - lᵀ V) / p to V, so every candidate's variance drops by v². These methods
    # are that arithmetic; :class:`torchrl_dr.collectors.MVRCollector` keeps V and σ².

    def _output_index(self, outputs: torch.Tensor | Sequence[int] | None) -> torch.Tensor | None:
        if outputs is None:
            return None
        idx = torch.as_tensor(outputs, dtype=torch.long, device=self._L.device).flatten()
        if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= self.output_dim):
            raise ValueError(f"outputs must be indices in [0, {self.output_dim}), got {idx.tolist()}")
        return idx

    @property
    def prior_variance(self) -> torch.Tensor:
        """α² per output [do]: the prior variance σ²_0, and the posterior variance far from the data."""
        return self.signal_std**2

    def whitened_cross_covariance(
        self,
        x: torch.Tensor | None = None,
        *,
        scaled: tuple[torch.Tensor, torch.Tensor] | None = None,
        outputs: torch.Tensor | Sequence[int] | None = None,
    ) -> torch.Tensor:
        """V = L^{-1} k(X, C) of candidates C: σ²_n(c, l) = α_l² - Σ_i V[l, i, c]².

        Valid with pending inputs (it ignores the targets).

        Args:
            x: normalised candidates C [m, di] (or pass ``scaled``).
            scaled: :meth:`scale_inputs` of the candidates, cached by the caller (instead of ``x``).
            outputs: indices of the outputs to compute (default: all).

        Returns:
            V [k, n, m] float64, k = ``len(outputs)`` (or do); [k, 0, m] with no data.

        Raises:
            ValueError: neither or both of ``x`` / ``scaled``, a wrong trailing dimension, or an
                output index out of range.
        """
        if (x is None) == (scaled is None):
            raise ValueError("pass exactly one of x (normalised candidates) or scaled (their scale_inputs)")
        if scaled is None:
            self._check_dim(x, self.input_dim, "x")
            _check_device(self.device, "GPDynamicsModel.whitened_cross_covariance", x=x)
            scaled = self.scale_inputs(x)
        else:
            _check_device(self.device, "GPDynamicsModel.whitened_cross_covariance", scaled=scaled[0])
        idx = self._output_index(outputs)
        k = self.kernel_scaled(self.scale_inputs(self.train_inputs), scaled)
        if idx is None:
            return solve_lower(self.cholesky, k)
        return solve_lower(self.cholesky[idx], k[idx])

    def cholesky_row(
        self, index: int, outputs: torch.Tensor | Sequence[int] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Row ``index`` of the factor L, split as (l, p): l = (L^{-1} k(X_{<i}, x_i))ᵀ and the pivot p.

        After :meth:`add_data` of one point at position i = n, this is the row [l, p] the point
        added: l [k, i], p = √(σ²(x_i) + λ (+ jitter)) [k].

        Args:
            index: the row i, 0 <= i < n.
            outputs: indices of the outputs (default: all).

        Returns:
            ``(l [k, index], p [k])`` float64 (views into the factor: do not modify).

        Raises:
            ValueError: ``index`` out of range or a bad output index.
        """
        if not isinstance(index, int) or not 0 <= index < self._n:
            raise ValueError(f"index must be an int in [0, {self._n}), got {index!r}")
        idx = self._output_index(outputs)
        row = self.cholesky[:, index, : index + 1] if idx is None else self.cholesky[idx, index, : index + 1]
        return row[:, :index], row[:, index]

    def cholesky_pivot(
        self, variance: torch.Tensor, outputs: torch.Tensor | Sequence[int] | None = None
    ) -> torch.Tensor:
        """The pivot p = √(σ² + λ) that a new point of posterior variance σ² adds to the factor.

        σ² is clamped at 0 and p² at 1e-12 α² (a point on top of the data in a noise-free GP).

        Args:
            variance: σ²_n(x_new, l) [k] of the outputs ``outputs``.
            outputs: indices of the outputs (default: all).

        Returns:
            p [k] float64.
        """
        _check_device(self.device, "GPDynamicsModel.cholesky_pivot", variance=variance)
        idx = self._output_index(outputs)
        lam = self.noise_var if idx is None else self.noise_var[idx]
        alpha = self.signal_std if idx is None else self.signal_std[idx]
        p2 = variance.clamp_min(0) + lam
        return p2.clamp_min(1e-12 * alpha**2).sqrt()

    def whitened_row_update(
        self,
        x_new: torch.Tensor,
        row: tuple[torch.Tensor, torch.Tensor],
        whitened: torch.Tensor,
        scaled: tuple[torch.Tensor, torch.Tensor],
        outputs: torch.Tensor | Sequence[int] | None = None,
    ) -> torch.Tensor:
        """The row v = (k(x_new, C) - lᵀ V) / p that adding x_new appends to V = L^{-1} k(X, C).

        Every candidate's posterior variance then drops by v²: σ²_{n+1}(c) = σ²_n(c) - v_c².

        Args:
            x_new: the normalised point added [di].
            row: its factor row (l [k, n], p [k]) (:meth:`cholesky_row`, or column c of V with
                :meth:`cholesky_pivot` when x_new is the candidate c).
            whitened: V [k, n, m] (any float dtype: l is cast to it for the product, which is then
                taken back to float64).
            scaled: :meth:`scale_inputs` of the candidates C.
            outputs: indices of the outputs V holds (default: all).

        Returns:
            v [k, m] float64.

        Raises:
            ValueError: shapes of ``row`` and ``whitened`` that do not match.
        """
        l, p = row
        _check_device(self.device, "GPDynamicsModel.whitened_row_update", x_new=x_new, l=l, p=p, whitened=whitened,
                      scaled=scaled[0])
        n = whitened.shape[1]
        if l.shape != (whitened.shape[0], n) or p.shape != (whitened.shape[0],):
            raise ValueError(
                f"row (l, p) must have shapes {(whitened.shape[0], n)} and {(whitened.shape[0],)} to match V "
                f"{tuple(whitened.shape)}, got {tuple(l.shape)} and {tuple(p.shape)}"
            )
        idx = self._output_index(outputs)
        k_new = self.kernel_scaled(self.scale_inputs(x_new[None]), scaled)
        k_new = k_new[:, 0] if idx is None else k_new[idx, 0]  # [k, m]
        if n > 0:
            proj = (l.to(whitened.dtype).unsqueeze(1) @ whitened).squeeze(1)
            return (k_new - proj.to(_DTYPE)) / p[:, None]
        return k_new / p[:, None]
