"""Maximum information gain Gamma_n of a multi-output GP, estimated over a candidate pool.

The paper (eq. "max info for gaus") defines, on the augmented input space
X_bar = S x A x {1, ..., d},

    Gamma_n(X_bar) = max_{x_1..x_n in X_bar} 0.5 log det(I_n + lambda^{-1} K_n).

With independent outputs (what :mod:`torchrl_dr.models` fits) the kernel on X_bar is block
diagonal, k((x, l), (x', l')) = 1[l = l'] k_l(x, x'), so Gamma_{nd} counts nd points spread
over the d outputs.

The exact maximum is NP-hard. This module gives three things over a finite candidate pool
C (m points of S x A, every output index attached to each, i.e. m d points of X_bar; points may
be chosen repeatedly, as in the definition):

* :func:`greedy_information_gain`: the greedy (log-det / max-variance) selection. The set
  function F(S) = 0.5 log det(I + lambda^{-1} K_S) is monotone submodular, so by Nemhauser,
  Wolsey & Fisher (1978) the greedy value after t steps is at least (1 - 1/e) times the
  maximum over the pool: greedy <= max_pool <= greedy / (1 - 1/e). Since C is a subset of
  X_bar, the greedy value is also a lower bound on the paper's Gamma_t; it is a
  (1 - 1/e)-approximation of the pool maximum, not of Gamma_t over the continuous domain.
* :func:`information_gain_upper_bound`: a certified upper bound on the pool maximum for any t,
  0.5 sum_i log(1 + t mu_i / lambda), mu_i the eigenvalues of the block-diagonal pool kernel
  matrix (proof in the docstring). Cheap for any t, also t = 10^30.
* :func:`information_gain_brute_force`: the exact pool maximum by enumeration (tiny pools only),
  the oracle of the tests.

Glossary (code name -> paper symbol):
    noise_var: lambda, the GP regulariser / noise variance.
    kernels: k_l, one ARD squared-exponential kernel per output l = 1..d.
    pool: the candidate points x in S x A (normalised inputs), [m, p].
    num_points: n d, the number of points of X_bar (t in the trace).
    gains[t-1]: 0.5 log(1 + sigma_{t-1}^2(x_t) / lambda), the t-th greedy increment.
    cumulative[t-1]: the greedy estimate of Gamma_t.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import gpytorch
import torch


__all__ = [
    "pool_kernel_matrices",
    "information_gain_of",
    "greedy_information_gain",
    "GreedyTrace",
    "information_gain_upper_bound",
    "information_gain_brute_force",
    "InformationGainEstimate",
    "uniform_pool",
    "pool_spectrum",
    "GREEDY_APPROX_FACTOR",
]

GREEDY_APPROX_FACTOR = 1.0 - 1.0 / math.e


def _check_finite_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")


def uniform_pool(num: int, dim: int, generator: torch.Generator) -> torch.Tensor:
    """Draws ``num`` candidate points uniformly in the normalised box [-1, 1]^dim (float64).

    Args:
        num: pool size m.
        dim: input dimension p = dim(S) + dim(A).
        generator: the random generator (explicit, for reproducibility).

    Returns:
        Tensor [num, dim].
    """
    if num < 1 or dim < 1:
        raise ValueError(f"num and dim must be >= 1, got num={num}, dim={dim}")
    return torch.rand(num, dim, generator=generator, dtype=torch.float64) * 2.0 - 1.0


def _check_pool(kernels: Sequence[gpytorch.kernels.Kernel], pool: torch.Tensor) -> torch.Tensor:
    if len(kernels) == 0:
        raise ValueError("kernels must hold at least one kernel (one per output)")
    if pool.ndim != 2 or pool.shape[0] == 0:
        raise ValueError(f"pool must have shape [m, p] with m >= 1, got {tuple(pool.shape)}")
    if not torch.isfinite(pool).all():
        raise ValueError("pool contains NaN or inf")
    return pool.to(torch.float64)


@torch.no_grad()
def pool_kernel_matrices(kernels: Sequence[gpytorch.kernels.Kernel], pool: torch.Tensor) -> torch.Tensor:
    """Evaluates every output's kernel on the pool.

    Args:
        kernels: k_l, one per output (d of them).
        pool: candidate inputs [m, p].

    Returns:
        Tensor [d, m, m] with entry [l, i, j] = k_l(pool_i, pool_j), float64.
    """
    pool = _check_pool(kernels, pool)
    mats = [k(pool, pool).to_dense().to(torch.float64) for k in kernels]
    return torch.stack(mats)


@torch.no_grad()
def information_gain_of(
    kernels: Sequence[gpytorch.kernels.Kernel],
    points: torch.Tensor,
    outputs: torch.Tensor,
    noise_var: float,
) -> float:
    """0.5 log det(I + lambda^{-1} K) of given points of X_bar (block-diagonal kernel).

    Args:
        kernels: k_l, one per output.
        points: inputs x_i [t, p].
        outputs: output index l_i of each point (long [t], values in 0..d-1).
        noise_var: lambda > 0.

    Returns:
        The information gain of the multiset {(x_i, l_i)} as a float.
    """
    _check_finite_positive("noise_var", float(noise_var))
    points = _check_pool(kernels, points)
    outputs = torch.as_tensor(outputs, dtype=torch.long).reshape(-1)
    if outputs.numel() != points.shape[0]:
        raise ValueError(f"outputs must have {points.shape[0]} entries, got {outputs.numel()}")
    if (outputs < 0).any() or (outputs >= len(kernels)).any():
        raise ValueError(f"outputs must lie in [0, {len(kernels) - 1}], got {outputs.tolist()}")
    total = 0.0
    for l, kernel in enumerate(kernels):
        sel = points[outputs == l]
        if sel.shape[0] == 0:
            continue
        k = kernel(sel, sel).to_dense().to(torch.float64)
        eye = torch.eye(sel.shape[0], dtype=torch.float64)
        total += 0.5 * torch.logdet(eye + k / noise_var).item()
    return total


@dataclass(frozen=True)
class GreedyTrace:
    """Result of :func:`greedy_information_gain`.

    Attributes:
        gains: [T] greedy increments 0.5 log(1 + sigma_{t-1}^2(x_t) / lambda), non-increasing.
        cumulative: [T] greedy estimate of Gamma_t for t = 1..T (cumulative sum of gains).
        indices: [T] pool index of the t-th chosen point.
        outputs: [T] output index l of the t-th chosen point.
    """

    gains: torch.Tensor
    cumulative: torch.Tensor
    indices: torch.Tensor
    outputs: torch.Tensor

    def value(self, t: int) -> float:
        """The greedy Gamma_t (0 for t = 0)."""
        if t < 0 or t > self.cumulative.numel():
            raise ValueError(f"t must lie in [0, {self.cumulative.numel()}], got {t}")
        return 0.0 if t == 0 else float(self.cumulative[t - 1])


@torch.no_grad()
def greedy_information_gain(
    kernels: Sequence[gpytorch.kernels.Kernel],
    pool: torch.Tensor,
    num_points: int,
    noise_var: float,
) -> GreedyTrace:
    """Greedy log-det maximisation of 0.5 log det(I + lambda^{-1} K) over pool x {1..d}.

    Each step adds the point (x, l) of largest posterior variance sigma_{t-1}^2(x, l) (the MVR
    rule of the paper's Algorithm 1 on X_bar), whose increment is 0.5 log(1 + sigma^2 /
    lambda) by the chain rule of the log-determinant; repeats are allowed. The posterior
    covariance of the pool is kept per output and updated by a rank-one downdate, so a step
    costs O(m^2) for the one output it touches.

    Guarantee: F(S) = 0.5 log det(I + lambda^{-1} K_S) is monotone submodular, so the greedy
    value after t steps is a (1 - 1/e)-approximation of the maximum over multisets of size t
    of the pool (Nemhauser et al., 1978): it lies in [(1 - 1/e) max, max]. It is a lower
    bound on the paper's Gamma_t, which maximises over the continuous X_bar.

    Args:
        kernels: k_l, one per output (d of them).
        pool: candidate inputs [m, p] (normalised).
        num_points: T = n d, number of greedy steps.
        noise_var: lambda > 0.

    Returns:
        A :class:`GreedyTrace` with the value for every t <= T.

    Raises:
        ValueError: on non-positive ``num_points`` / ``noise_var`` or a malformed pool.
    """
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points}")
    _check_finite_positive("noise_var", float(noise_var))
    cov = pool_kernel_matrices(kernels, pool).clone()  # [d, m, m]
    var = torch.diagonal(cov, dim1=-2, dim2=-1).clone()  # [d, m]
    d, m = var.shape
    gains = torch.empty(num_points, dtype=torch.float64)
    indices = torch.empty(num_points, dtype=torch.long)
    outputs = torch.empty(num_points, dtype=torch.long)
    for t in range(num_points):
        flat = int(torch.argmax(var))
        l, j = divmod(flat, m)
        v = float(var[l, j])
        gains[t] = 0.5 * math.log1p(max(v, 0.0) / noise_var)
        indices[t] = j
        outputs[t] = l
        col = cov[l, :, j].clone()
        cov[l].sub_(torch.outer(col, col), alpha=1.0 / (v + noise_var))
        var[l] = torch.diagonal(cov[l]).clamp_min(0.0)  # round-off only: variances are >= 0
    return GreedyTrace(gains=gains, cumulative=torch.cumsum(gains, 0), indices=indices, outputs=outputs)


@torch.no_grad()
def information_gain_upper_bound(
    kernels: Sequence[gpytorch.kernels.Kernel] | None,
    pool: torch.Tensor | None,
    num_points: float,
    noise_var: float,
    eigenvalues: torch.Tensor | None = None,
) -> float:
    """Certified upper bound on the pool maximum of the information gain, for any t.

    For a multiset S of t points of the augmented pool with counts w (sum w = t) and
    selection matrix E (E^T E = W = diag(w)), Sylvester's identity gives
    det(I + lambda^{-1} E K E^T) = det(I + lambda^{-1} K^{1/2} W K^{1/2}); since W <= t I,
    this is at most det(I + t K / lambda). Hence

        max_{|S| = t} F(S) <= 0.5 sum_i log(1 + t mu_i / lambda),

    mu_i the eigenvalues of the block-diagonal [md, md] pool kernel matrix (the union of
    the d per-output spectra). Loose by about 0.5 r log(m) for rank r, but valid for any t.

    Args:
        kernels: k_l, one per output (ignored when ``eigenvalues`` is given).
        pool: candidate inputs [m, p] (ignored when ``eigenvalues`` is given).
        num_points: t (may be a float, e.g. 1e30).
        noise_var: lambda > 0.
        eigenvalues: optional precomputed spectrum (all outputs concatenated).

    Returns:
        The upper bound as a float.
    """
    _check_finite_positive("noise_var", float(noise_var))
    if not math.isfinite(num_points) or num_points < 0:
        raise ValueError(f"num_points must be finite and >= 0, got {num_points}")
    if eigenvalues is None:
        if kernels is None or pool is None:
            raise ValueError("give either kernels and pool, or eigenvalues")
        eigenvalues = pool_spectrum(kernels, pool)
    mu = eigenvalues.clamp_min(0.0)
    return float(0.5 * torch.log1p(num_points * mu / noise_var).sum())


@torch.no_grad()
def pool_spectrum(kernels: Sequence[gpytorch.kernels.Kernel], pool: torch.Tensor) -> torch.Tensor:
    """Eigenvalues of the block-diagonal pool kernel matrix, all outputs concatenated [d m]."""
    mats = pool_kernel_matrices(kernels, pool)
    return torch.linalg.eigvalsh(mats).reshape(-1)


@torch.no_grad()
def information_gain_brute_force(
    kernels: Sequence[gpytorch.kernels.Kernel],
    pool: torch.Tensor,
    num_points: int,
    noise_var: float,
    max_combinations: int = 200_000,
) -> float:
    """Exact maximum of 0.5 log det(I + lambda^{-1} K_S) over multisets S of pool x {1..d}.

    Enumerates every multiset of size t of the m d augmented points: tiny pools only.

    Args:
        kernels: k_l, one per output.
        pool: candidate inputs [m, p].
        num_points: t, the multiset size.
        noise_var: lambda > 0.
        max_combinations: refuse (ValueError) if the enumeration is larger than this.

    Returns:
        The exact pool maximum as a float.
    """
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points}")
    _check_finite_positive("noise_var", float(noise_var))
    mats = pool_kernel_matrices(kernels, pool)
    d, m, _ = mats.shape
    size = d * m
    count = math.comb(size + num_points - 1, num_points)
    if count > max_combinations:
        raise ValueError(
            f"brute force over {count} multisets exceeds max_combinations={max_combinations}"
        )
    big = torch.block_diag(*mats)  # [md, md]
    combos = torch.tensor(
        list(itertools.combinations_with_replacement(range(size), num_points)), dtype=torch.long
    )
    sub = big[combos[:, :, None], combos[:, None, :]]  # [count, t, t]
    eye = torch.eye(num_points, dtype=torch.float64)
    values = 0.5 * torch.logdet(eye + sub / noise_var)
    return float(values.max())


class InformationGainEstimate:
    """Gamma_t as a function of t: greedy where computed, the spectral upper bound beyond.

    For t <= ``max_greedy`` the value is the greedy estimate (a (1 - 1/e)-approximation from
    below of the pool maximum); for larger t it is :func:`information_gain_upper_bound`
    (certified for the pool). The function is non-decreasing in t, since
    greedy(T) <= pool max(T) <= upper bound(T) <= upper bound(t) for t >= T.
    :meth:`source` says which of the two a value came from.

    Args:
        kernels: k_l, one per output.
        pool: candidate inputs [m, p].
        noise_var: lambda > 0.
        max_greedy: number of greedy steps computed once at construction.
    """

    def __init__(
        self,
        kernels: Sequence[gpytorch.kernels.Kernel],
        pool: torch.Tensor,
        noise_var: float,
        max_greedy: int = 2048,
    ) -> None:
        self.noise_var = float(noise_var)
        self.trace = greedy_information_gain(kernels, pool, max_greedy, noise_var)
        self.eigenvalues = pool_spectrum(kernels, pool)
        self.max_greedy = int(max_greedy)

    def source(self, t: float) -> str:
        """``"greedy"`` if Gamma_t comes from the greedy trace, else ``"spectral_upper"``."""
        return "greedy" if t <= self.max_greedy else "spectral_upper"

    def __call__(self, t: float) -> float:
        """Gamma_t for t >= 0 (non-integer t is rounded up to the next integer for the trace)."""
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"t must be finite and >= 0, got {t}")
        if t <= self.max_greedy:
            return self.trace.value(int(math.ceil(t)))
        return information_gain_upper_bound(None, None, t, self.noise_var, eigenvalues=self.eigenvalues)
