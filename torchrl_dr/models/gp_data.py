"""The data of the exact GP: holding X, Y and the Cholesky factor L, and adding to them.

:class:`GPData` is a base of :class:`~torchrl_dr.models.gp.GPDynamicsModel` (it holds no state of
its own): the buffers ``_x`` [capacity, di], ``_y`` [capacity, do], ``_L`` [do, capacity,
capacity], ``_jitter`` and the counts ``_n`` / ``_n_pending`` are the model's. Adding data is an
incremental (block) Cholesky update of L, never a refit; inputs may be added *pending* (targets
still unknown), since the posterior variance does not depend on the targets (MVR's batch mode).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_dr.models.linalg import cholesky_with_jitter, solve_lower
from torchrl_dr.models.transition import DTYPE as _DTYPE
from torchrl_dr.models.transition import check_device as _check_device
from torchrl_dr.models.transition import check_finite as _check_finite

__all__ = ["GPData"]


class GPData:
    """Holding and adding the GP's data X, Y and its factor L (a base of ``GPDynamicsModel``)."""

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
        if y is not None:
            self._check_dim(y, self.output_dim, "y")
        _check_device(self.device, "GPDynamicsModel (training data)", x=x, y=y)
        x = x.to(_DTYPE).reshape(-1, self.input_dim)
        _check_finite(x, "training inputs")
        if y is not None:
            y = y.to(_DTYPE).reshape(-1, self.output_dim)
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
            _check_device(self.device, "GPDynamicsModel.add_data", cross_rows=cross_rows)
            cross_rows = cross_rows.to(_DTYPE)
            if cross_rows.shape != (len(given), q, n):
                raise ValueError(f"cross_rows must have shape {(len(given), q, n)}, got {tuple(cross_rows.shape)}")
            _check_finite(cross_rows, "cross_rows")
        dev = self._x.device
        given = given.to(dev)
        cross = torch.empty(do, q, n, dtype=_DTYPE, device=dev)
        if len(given):
            cross[given] = cross_rows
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
        _check_device(self.device, "GPDynamicsModel.set_pending_targets", y=y)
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

    def fit(self, data: TensorDictBase, incremental: bool = False) -> GPData:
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
