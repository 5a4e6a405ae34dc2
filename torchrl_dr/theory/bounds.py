"""Confidence parameter beta_n(delta), Lemma 1 and the sample complexities of the paper.

Formulas, as the paper states and derives them:

* Vakili et al. (2021), fixed x (paper's Lemma "vakili beta"):
  beta(delta) = B + (sigma / lambda) sqrt(2 log(2 / delta)).
* Uniform over a discretisation D_n (paper's Lemma "confidence_single_output_discretized",
  multi-output version of Lemma "uniform vakili bound", |D_n(S x A x I)| <= C B^p n^{p/2} d):
  beta_n(delta) = 2B + beta(delta / (3 C (B + sqrt(n) beta(2 delta / (3n)))^p n^{p/2} d)).
* Lemma 1 (modelerror), eq. "pre learning error bound":
  ||mu_n(s, a) - f(s, a)||_2 <= 2e beta_n d sqrt(Gamma_{nd} / n) + 2d / sqrt(n).
* Theorem 1 (KL), Proposition 2 (chi^2), Proposition 3 (TV): N such that
  max_s |V^R_{pi_N, f}(s) - V^R_{pi*, f}(s)| <= epsilon with probability 1 - delta:

      N_KL   = C_O exp(k (2 - gamma) / ((1 - gamma) alpha_kl))
               gamma^2 c_L beta_N^2 d^2 Gamma_{Nd} / ((1 - gamma)^4 rho^2 epsilon^2 sigma^2),
      N_chi2 = C_O ((1 + 2 rho) / (sqrt(1 + 2 rho) - 1))^4
               gamma^4 c_L beta_N^2 d^2 Gamma_{Nd} / ((1 - gamma)^8 epsilon^4 sigma^2),
      N_TV   = C_O (2 + rho)^2 / rho^2
               gamma^2 c_L beta_N^2 d^2 Gamma_{Nd} / ((1 - gamma)^4 epsilon^2 sigma^2).

  The theorem statements hide the leading constant C_O, the factor c_L = 2e that the proofs
  carry from Lemma 1 and the 1 / sigma^2 of the Gaussian-mean lemma (lemma "error bound"):
  all three are explicit keyword arguments here (``constant``, ``lemma_constant``,
  ``sigma``). Setting ``constant=1, lemma_constant=1, sigma=1`` recovers the statements
  literally. KL exponent: Theorem 1 writes exp((2 - gamma) / ((1 - gamma) alpha_kl)) (k = 1,
  ``kl_exponent="theorem"``); the last line of its proof reads exp(2 / ((1 - gamma) alpha_kl))
  exp(2 / alpha_kl) = exp(2 (2 - gamma) / ((1 - gamma) alpha_kl)) (k = 2,
  ``kl_exponent="proof"``). alpha_kl in (0, 1 / (2 (1 - gamma) rho)) is problem dependent.

Because beta_N and Gamma_{Nd} depend on N, the sample complexity is the smallest N with
N >= RHS(N) (:func:`solve_sample_complexity`).

Glossary (code name -> paper symbol):
    B: RKHS norm bound B of every output of f.
    sigma: transition-noise std sigma (P_f(s, a) = N(f(s, a), sigma^2 I); also the
        sub-Gaussian noise parameter of Vakili's bound).
    noise_var: lambda, the GP regulariser (noise variance of the GP).
    input_dim: p, dim(S x A).  state_dim: d, dim(S) (number of GP outputs).
    disc_constant: C of the discretisation assumption (|D_n| <= C B^p n^{p/2}).
    discount: gamma.  rho: radius rho of the uncertainty set.  epsilon: epsilon.  delta: delta.
    info_gain: Gamma_t as a callable of t (see :mod:`torchrl_dr.theory.information_gain`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from torchrl_dr.registry import DIVERGENCES

__all__ = [
    "beta_fixed",
    "beta_n",
    "lemma1_model_error_bound",
    "kl_rhs",
    "chi2_rhs",
    "tv_rhs",
    "solve_sample_complexity",
    "SampleComplexity",
    "sample_complexity",
]

LEMMA1_CONSTANT = 2.0 * math.e


def _pos(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return value


def _open_unit(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or not 0.0 < value < 1.0:
        raise ValueError(f"{name} must lie in (0, 1), got {value!r}")
    return value


def beta_fixed(delta: float, B: float, sigma: float, noise_var: float) -> float:
    """beta(delta) = B + (sigma / lambda) sqrt(2 log(2 / delta)) (paper's Lemma "vakili beta").

    Args:
        delta: failure probability delta in (0, 1).
        B: RKHS norm bound B > 0.
        sigma: sub-Gaussian noise parameter sigma > 0.
        noise_var: GP regulariser lambda > 0.

    Returns:
        beta(delta).
    """
    _open_unit("delta", delta)
    _pos("B", B)
    _pos("sigma", sigma)
    _pos("noise_var", noise_var)
    return B + (sigma / noise_var) * math.sqrt(2.0 * math.log(2.0 / delta))


def beta_n(n: float, delta: float, B: float, sigma: float, noise_var: float, input_dim: int, state_dim: int = 1,
           disc_constant: float = 1.0) -> float:
    """Uniform confidence parameter beta_n(delta) (paper's Lemma "confidence_single_output_discretized").

    beta_n(delta) = 2B + beta(delta / (3 C (B + sqrt(n) beta(2 delta / (3n)))^p n^{p/2} d)),
    where the factor d is the multi-output discretisation |D_n(S x A x I)| <= C B^p n^{p/2} d
    (paper's Assumption "Discretization"); ``state_dim=1`` gives the single-output lemma.

    Args:
        n: number of samples n >= 1 (a float is allowed for very large n).
        delta: failure probability delta in (0, 1).
        B: RKHS norm bound B.
        sigma: noise parameter sigma.
        noise_var: GP regulariser lambda.
        input_dim: p = dim(S x A).
        state_dim: d, number of outputs.
        disc_constant: C of the discretisation assumption (default 1).

    Returns:
        beta_n(delta).
    """
    n = float(n)
    if not math.isfinite(n) or n < 1:
        raise ValueError(f"n must be finite and >= 1, got {n!r}")
    if input_dim < 1 or state_dim < 1:
        raise ValueError(f"input_dim and state_dim must be >= 1, got {input_dim}, {state_dim}")
    _pos("disc_constant", disc_constant)
    inner = beta_fixed(2.0 * delta / (3.0 * n), B, sigma, noise_var)  # 2 delta / 3n < 1 for n >= 1
    # log of the union-bound size, computed in logs so n = 1e30 does not overflow
    log_size = (
        math.log(3.0 * disc_constant * state_dim)
        + input_dim * math.log(B + math.sqrt(n) * inner)
        + 0.5 * input_dim * math.log(n)
    )
    log_inv = math.log(2.0) - math.log(delta) + log_size  # log(2 / delta'), delta' = delta / size
    beta_of_delta_prime = B + (sigma / noise_var) * math.sqrt(2.0 * log_inv)
    return 2.0 * B + beta_of_delta_prime


def lemma1_model_error_bound(
    n: float,
    beta: float,
    state_dim: int,
    info_gain: float,
    lemma_constant: float = LEMMA1_CONSTANT,
    discretisation_term: bool = True,
) -> float:
    """Right-hand side of Lemma 1 (modelerror), eq. "pre learning error bound".

    ||mu_n(s, a) - f(s, a)||_2 <= c_L beta_n d sqrt(Gamma_{nd} / n) + 2d / sqrt(n),
    uniformly over S x A, with c_L = 2e in the paper.

    Args:
        n: number of MVR samples n >= 1.
        beta: beta_n(delta).
        state_dim: d.
        info_gain: Gamma_{nd}.
        lemma_constant: c_L (default 2e).
        discretisation_term: add the 2d / sqrt(n) discretisation term (default True).

    Returns:
        The bound on the sup-norm model error.
    """
    n = _pos("n", n)
    if info_gain < 0 or not math.isfinite(info_gain):
        raise ValueError(f"info_gain must be finite and >= 0, got {info_gain!r}")
    value = lemma_constant * beta * state_dim * math.sqrt(info_gain / n)
    if discretisation_term:
        value += 2.0 * state_dim / math.sqrt(n)
    return value


def _check_common(discount: float, epsilon: float, sigma: float) -> None:
    _open_unit("discount", discount)
    eps = _pos("epsilon", epsilon)
    if eps >= 1.0 / (1.0 - discount):
        raise ValueError(f"epsilon must lie in (0, 1/(1-gamma)) = (0, {1 / (1 - discount)}), got {eps}")
    _pos("sigma", sigma)


def _core(beta: float, state_dim: int, info_gain: float, sigma: float, lemma_constant: float) -> float:
    if info_gain < 0 or not math.isfinite(info_gain):
        raise ValueError(f"info_gain must be finite and >= 0, got {info_gain!r}")
    return lemma_constant * beta**2 * state_dim**2 * info_gain / sigma**2


def kl_rhs(
    beta: float, state_dim: int, info_gain: float, *, discount: float, rho: float, epsilon: float, sigma: float,
    alpha_kl: float | None = None, constant: float = 1.0, lemma_constant: float = LEMMA1_CONSTANT,
    kl_exponent: Literal["theorem", "proof"] = "theorem",
) -> float:
    """Theorem 1 (KL uncertainty set): right-hand side of N for given beta_N and Gamma_{Nd}.

    C_O exp(k (2 - gamma) / ((1 - gamma) alpha_kl)) gamma^2 c_L beta^2 d^2 Gamma
    / ((1 - gamma)^4 rho^2 epsilon^2 sigma^2), k = 1 (``"theorem"``) or 2 (``"proof"``).

    Args:
        beta: beta_N(delta).
        state_dim: d.
        info_gain: Gamma_{Nd}.
        discount: gamma in (0, 1).
        rho: KL radius rho > 0.
        epsilon: target precision epsilon in (0, 1 / (1 - gamma)).
        sigma: transition-noise std sigma.
        alpha_kl: problem-dependent alpha_kl in (0, 1 / (2 (1 - gamma) rho)); default (None)
            is the supremum 1 / (2 (1 - gamma) rho), the most optimistic admissible value.
        constant: C_O, the constant hidden by O(.) (default 1).
        lemma_constant: c_L from Lemma 1 (default 2e; 1 reproduces the statement).
        kl_exponent: ``"theorem"`` (statement) or ``"proof"`` (end of the appendix proof).

    Returns:
        The right-hand side as a float (may be inf if the exponential overflows).
    """
    _check_common(discount, epsilon, sigma)
    rho = _pos("rho", rho)
    upper = 1.0 / (2.0 * (1.0 - discount) * rho)
    alpha = upper if alpha_kl is None else _pos("alpha_kl", alpha_kl)
    if alpha > upper * (1 + 1e-12):
        raise ValueError(f"alpha_kl must lie in (0, 1/(2(1-gamma)rho)) = (0, {upper}), got {alpha}")
    if kl_exponent not in ("theorem", "proof"):
        raise ValueError(f"kl_exponent must be 'theorem' or 'proof', got {kl_exponent!r}")
    k = 1.0 if kl_exponent == "theorem" else 2.0
    log_exp = k * (2.0 - discount) / ((1.0 - discount) * alpha)
    poly = (
        _pos("constant", constant)
        * discount**2
        * _core(beta, state_dim, info_gain, sigma, lemma_constant)
        / ((1.0 - discount) ** 4 * rho**2 * epsilon**2)
    )
    if poly == 0.0:
        return 0.0
    log_total = log_exp + math.log(poly)
    return math.exp(log_total) if log_total < 709.0 else math.inf


def chi2_rhs(
    beta: float, state_dim: int, info_gain: float, *, discount: float, rho: float, epsilon: float, sigma: float,
    constant: float = 1.0, lemma_constant: float = LEMMA1_CONSTANT,
) -> float:
    """Proposition 2 (chi^2 uncertainty set): right-hand side of N.

    C_O ((1 + 2 rho) / (sqrt(1 + 2 rho) - 1))^4 gamma^4 c_L beta^2 d^2 Gamma
    / ((1 - gamma)^8 epsilon^4 sigma^2).

    Args: as :func:`kl_rhs` (without ``alpha_kl`` / ``kl_exponent``).

    Returns:
        The right-hand side as a float.
    """
    _check_common(discount, epsilon, sigma)
    rho = _pos("rho", rho)
    c = (1.0 + 2.0 * rho) / (math.sqrt(1.0 + 2.0 * rho) - 1.0)
    return (
        _pos("constant", constant)
        * c**4
        * discount**4
        * _core(beta, state_dim, info_gain, sigma, lemma_constant)
        / ((1.0 - discount) ** 8 * epsilon**4)
    )


def tv_rhs(
    beta: float, state_dim: int, info_gain: float, *, discount: float, rho: float, epsilon: float, sigma: float,
    constant: float = 1.0, lemma_constant: float = LEMMA1_CONSTANT,
) -> float:
    """Proposition 3 (TV uncertainty set): right-hand side of N.

    C_O (2 + rho)^2 / rho^2 gamma^2 c_L beta^2 d^2 Gamma / ((1 - gamma)^4 epsilon^2 sigma^2).

    Args: as :func:`chi2_rhs`; rho in (0, 1].

    Returns:
        The right-hand side as a float.
    """
    _check_common(discount, epsilon, sigma)
    rho = _pos("rho", rho)
    if rho > 1.0:
        raise ValueError(f"TV radius rho must lie in (0, 1], got {rho}")
    return (
        _pos("constant", constant)
        * (2.0 + rho) ** 2
        / rho**2
        * discount**2
        * _core(beta, state_dim, info_gain, sigma, lemma_constant)
        / ((1.0 - discount) ** 4 * epsilon**2)
    )


def solve_sample_complexity(rhs: Callable[[float], float], n_max: float = 1e300) -> float:
    """Smallest N >= 1 with N >= rhs(N) (a fixed point of the implicit bound).

    Doubles N until N >= rhs(N), then bisects (on a log scale) between the last failing and
    the first passing N, and returns the integer ceiling when N < 2^53 (else the float).
    Assumes rhs(N) / N is non-increasing past the crossing, which holds for the paper's
    bounds (beta_N^2 grows like log N, Gamma_{Nd} sublinearly).

    Args:
        rhs: N -> right-hand side of the bound at N.
        n_max: give up above this N.

    Returns:
        N, or ``math.inf`` if no N <= n_max satisfies the bound.
    """
    if rhs(1.0) <= 1.0:
        return 1.0
    lo, hi = 1.0, 2.0
    while not hi >= rhs(hi):
        lo, hi = hi, hi * 2.0
        if hi > n_max:
            return math.inf
    for _ in range(200):
        mid = math.sqrt(lo * hi) if hi > 4 * lo else 0.5 * (lo + hi)
        if mid >= rhs(mid):
            hi = mid
        else:
            lo = mid
        if hi - lo <= max(1.0, 1e-12 * hi):
            break
    if hi < 2.0**53:
        n = float(math.ceil(lo))
        while n < rhs(n):
            n += 1.0
        return n
    return hi


@dataclass(frozen=True)
class SampleComplexity:
    """N for one uncertainty set, with the quantities at that N.

    Attributes:
        divergence: ``"kl"``, ``"chi2"`` or ``"tv"``.
        n: the sample complexity N (inf if not found below n_max).
        beta: beta_N(delta) at that N.
        info_gain: Gamma_{Nd} at that N.
        info_gain_source: where Gamma came from (e.g. ``"greedy"``, ``"spectral_upper"``).
    """

    divergence: str
    n: float
    beta: float
    info_gain: float
    info_gain_source: str


def sample_complexity(
    divergence: str,
    *,
    info_gain: Callable[[float], float],
    state_dim: int,
    input_dim: int,
    discount: float,
    rho: float,
    epsilon: float,
    delta: float,
    B: float = 1.0,
    sigma: float = 0.01,
    noise_var: float | None = None,
    disc_constant: float = 1.0,
    constant: float = 1.0,
    lemma_constant: float = LEMMA1_CONSTANT,
    alpha_kl: float | None = None,
    kl_exponent: Literal["theorem", "proof"] = "theorem",
    info_gain_source: Callable[[float], str] | None = None,
    n_max: float = 1e300,
) -> SampleComplexity:
    """Sample complexity N of MVR for one uncertainty set, solving N >= RHS(N).

    Args:
        divergence: ``"kl"`` (Theorem 1), ``"chi2"`` (Proposition 2) or ``"tv"`` (Proposition 3).
        info_gain: t -> Gamma_t (called at t = N d).
        state_dim: d = dim(S).
        input_dim: p = dim(S x A).
        discount: gamma.
        rho: radius rho.
        epsilon: precision epsilon.
        delta: failure probability delta.
        B: RKHS norm bound (default 1).
        sigma: transition-noise std sigma (default 0.01, the GP noise std of the paper's runs).
        noise_var: lambda (default sigma^2).
        disc_constant: C of the discretisation assumption (default 1).
        constant: C_O hidden by O(.) (default 1).
        lemma_constant: c_L from Lemma 1 (default 2e).
        alpha_kl: KL only, see :func:`kl_rhs`.
        kl_exponent: KL only, see :func:`kl_rhs`.
        info_gain_source: optional t -> label of where Gamma_t came from.
        n_max: search limit.

    Returns:
        A :class:`SampleComplexity`.
    """
    if divergence not in DIVERGENCES:
        raise ValueError(f"divergence must be one of {DIVERGENCES}, got {divergence!r}")
    _open_unit("delta", delta)
    lam = sigma**2 if noise_var is None else noise_var
    common = dict(discount=discount, rho=rho, epsilon=epsilon, sigma=sigma, constant=constant,
                  lemma_constant=lemma_constant)

    def beta_of(n: float) -> float:
        return beta_n(n, delta, B, sigma, lam, input_dim, state_dim, disc_constant)

    def rhs(n: float) -> float:
        b, g = beta_of(n), info_gain(n * state_dim)
        if divergence == "kl":
            return kl_rhs(b, state_dim, g, alpha_kl=alpha_kl, kl_exponent=kl_exponent, **common)
        if divergence == "chi2":
            return chi2_rhs(b, state_dim, g, **common)
        return tv_rhs(b, state_dim, g, **common)

    rhs(1.0)  # validates every argument before the search
    n = solve_sample_complexity(rhs, n_max=n_max)
    if math.isinf(n):
        return SampleComplexity(divergence, n, math.nan, math.nan, "none")
    source = info_gain_source(n * state_dim) if info_gain_source is not None else "given"
    return SampleComplexity(divergence, n, beta_of(n), info_gain(n * state_dim), source)
