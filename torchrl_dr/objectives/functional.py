"""Exact robust expectation operators: the inner problem of a distributionally robust backup.

For each (s, a) the robust Bellman operator needs inf { E_p[V] : D(p || p_hat) <= rho } where p_hat
is the nominal next-state law. Here p_hat is discrete: K atoms (samples of V(s')) with weights
w (uniform unless given), and p ranges over distributions on the same K atoms.

Glossary (code name -> paper symbol):
    values    -> V(s'_k), the K atoms (any real numbers; in RFQI they lie in [0, 1/(1-gamma)])
    weights   -> p_hat, the nominal probabilities of the atoms
    rho       -> rho, the radius of the uncertainty set
    alpha     -> alpha, the KL dual variable (alpha >= 0)
    eta       -> eta, the chi-square dual variable
    c         -> c_2(rho) = sqrt(1 + 2 rho) (Cressie-Read k = 2)

Divergence conventions (see docs / reference notes section 7):
    tv:   D = 1/2 sum_i |p_i - p_hat_i|, rho in (0, 1]: rho is the probability mass an adversary
          may move. The worst case moves mass rho from the highest atoms onto the lowest one.
          Total variation does not require p << p_hat, so zero-weight atoms may receive mass.
    kl:   D = sum_i p_i log(p_i / p_hat_i), rho > 0, via the dual
          sup_{alpha >= 0} { -alpha log E_p_hat[exp(-V / alpha)] - alpha rho }.
    chi2: D = 1/2 sum_i (p_i - p_hat_i)^2 / p_hat_i, rho > 0, via the dual
          sup_eta { eta - sqrt(1 + 2 rho) sqrt(E_p_hat[(eta - V)_+^2]) }
          (p >= 0 is part of this dual: atoms above eta* get no mass).

All three are exact (up to floating point), batched over any leading shape and differentiable in
``values``: the gradient of the result with respect to ``values`` is the worst-case distribution
p* (envelope theorem), which the tests use as a primal certificate.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from torchrl_dr.registry import DIVERGENCES

__all__ = ["worst_case_expectation", "check_rho", "rho_in_range", "RHO_RANGES"]

#: the radius range (low, high] of each divergence's uncertainty set: tv (0, 1]; kl, chi2 (0, inf). The one
#: home of the rule: :func:`check_rho` (the losses, the planners) and the config's checks read it.
RHO_RANGES: dict[str, tuple[float, float]] = {"tv": (0.0, 1.0), "kl": (0.0, math.inf), "chi2": (0.0, math.inf)}

# Bisection on log(beta), beta = 1/alpha in units of the value range of each row. The bracket
# [-30, 30] covers KL radii from ~1e-26 up to the point where the answer is the minimum; 40 halvings
# leave a relative error of 6e-11 on beta, and the dual value is stationary in alpha (second order).
_KL_LOG_BETA_LO = -30.0
_KL_LOG_BETA_HI = 30.0
_KL_BISECTION_STEPS = 40
_WEIGHT_SUM_ATOL = 1e-5


def check_rho(rho: float | Tensor, divergence: str, what: str = "rho") -> Tensor:
    """Checks the uncertainty-set radius ρ against its divergence's range.

    Args:
        rho: radius ρ, a scalar or a tensor of per-sample radii ρ(s, a).
        divergence: ``"tv"`` (ρ in (0, 1]), ``"kl"`` or ``"chi2"`` (ρ in (0, ∞)).
        what: name used in the error message (e.g. ``"per-sample rho"``).

    Returns:
        ``rho`` as a tensor (float64 when a Python number was given).

    Raises:
        ValueError: an unknown divergence, or a ρ that is NaN/inf or outside the range.
    """
    if divergence not in DIVERGENCES:
        raise ValueError(f"divergence must be one of {DIVERGENCES}, got {divergence!r}")
    rho_t = rho if isinstance(rho, Tensor) else torch.as_tensor(float(rho), dtype=torch.float64)
    lower, upper = RHO_RANGES[divergence]
    if not torch.isfinite(rho_t).all() or bool((rho_t <= lower).any()) or bool((rho_t > upper).any()):
        expected = "(0, 1]" if divergence == "tv" else "(0, inf)"
        got = rho_t.item() if rho_t.numel() == 1 else f"values in [{rho_t.min().item()}, {rho_t.max().item()}]"
        raise ValueError(f"{what} for {divergence!r} must be finite and lie in {expected}, got {got}")
    return rho_t


def rho_in_range(rho: float, divergence: str) -> bool:
    """Whether a scalar radius lies in :data:`RHO_RANGES` of ``divergence`` (finite, low < rho <= high).

    Args:
        rho: the radius.
        divergence: a key of :data:`RHO_RANGES`.

    Returns:
        True when :func:`check_rho` accepts ``rho``.
    """
    low, high = RHO_RANGES[divergence]
    return math.isfinite(float(rho)) and low < float(rho) <= high


def _check_inputs(
    values: Tensor, rho: float | Tensor, divergence: str, weights: Tensor | None
) -> tuple[Tensor, Tensor]:
    if not isinstance(values, Tensor):
        raise ValueError(f"values must be a torch.Tensor, got {type(values).__name__}")
    if values.ndim < 1 or values.shape[-1] < 1:
        raise ValueError(
            f"values must have shape [..., K] with K >= 1, got shape {tuple(values.shape)}"
        )
    if not values.is_floating_point():
        raise ValueError(f"values must be a floating point tensor, got dtype {values.dtype}")
    if not torch.isfinite(values).all():
        raise ValueError("values contains NaN or inf; expected finite V(s') samples")
    batch_shape = values.shape[:-1]
    rho_t = check_rho(torch.as_tensor(rho, dtype=values.dtype, device=values.device), divergence)
    try:
        rho_t = torch.broadcast_to(rho_t, batch_shape)
    except RuntimeError as err:
        raise ValueError(
            f"rho of shape {tuple(rho_t.shape)} does not broadcast to the batch shape "
            f"{tuple(batch_shape)} of values {tuple(values.shape)}"
        ) from err
    if weights is None:
        k = values.shape[-1]
        w = torch.full_like(values, 1.0 / k)
    else:
        if not isinstance(weights, Tensor):
            raise ValueError(f"weights must be a torch.Tensor, got {type(weights).__name__}")
        try:
            w = torch.broadcast_to(weights.to(values.dtype), values.shape)
        except RuntimeError as err:
            raise ValueError(
                f"weights of shape {tuple(weights.shape)} do not broadcast to values "
                f"{tuple(values.shape)}"
            ) from err
        if not torch.isfinite(w).all() or (w < 0).any():
            raise ValueError("weights must be finite and non-negative (nominal probabilities)")
        total = w.sum(-1)
        if ((total - 1).abs() > _WEIGHT_SUM_ATOL).any():
            raise ValueError(
                "weights must sum to 1 over the last dim (within "
                f"{_WEIGHT_SUM_ATOL}); got sums in [{total.min().item()}, {total.max().item()}]"
            )
    return rho_t, w


def worst_case_expectation(
    values: Tensor,
    rho: float | Tensor,
    divergence: Literal["tv", "kl", "chi2"],
    weights: Tensor | None = None,
) -> Tensor:
    """Worst-case expectation inf { E_p[V] : D(p || p_hat) <= rho } over distributions on K atoms.

    Args:
        values: atoms V(s'_k), shape [..., K], finite.
        rho: uncertainty-set radius rho, a float or a tensor broadcastable to ``values.shape[:-1]``;
            in (0, 1] for ``"tv"``, > 0 for ``"kl"`` and ``"chi2"``.
        divergence: ``"tv"`` (1/2 L1, sort-based closed form), ``"kl"`` (1-D concave dual in
            alpha, solved by bisection on log alpha) or ``"chi2"`` (1-D concave dual in eta,
            solved exactly: it is piecewise of closed form between sorted atoms).
        weights: nominal probabilities p_hat, shape broadcastable to [..., K], non-negative,
            summing to 1. ``None`` means uniform 1/K.

    Returns:
        Tensor of shape [...] (the dtype of ``values``). Its gradient with respect to ``values``
        is the worst-case distribution p*.

    Raises:
        ValueError: non-finite values, rho out of range, unknown divergence, bad weights.
    """
    rho_t, w = _check_inputs(values, rho, divergence, weights)
    if divergence == "tv":
        return _tv(values, rho_t, w)
    if divergence == "kl":
        return _kl(values, rho_t, w)
    return _chi2(values, rho_t, w)


def _tv(values: Tensor, rho: Tensor, w: Tensor) -> Tensor:
    """Move mass rho from the highest atoms to the lowest one (exact for 1/2 L1 <= rho)."""
    v_sorted, order = values.sort(dim=-1, descending=True)
    w_sorted = w.gather(-1, order)
    mass_above = w_sorted.cumsum(-1) - w_sorted  # nominal mass strictly above each atom
    removed = torch.minimum((rho.unsqueeze(-1) - mass_above).clamp_min(0.0), w_sorted)
    v_min = values.min(dim=-1).values
    return ((w_sorted - removed) * v_sorted).sum(-1) + rho * v_min


def _support_min(values: Tensor, w: Tensor) -> Tensor:
    """Minimum of values over atoms of positive nominal weight (differentiable)."""
    inf = torch.finfo(values.dtype).max
    return torch.where(w > 0, values, torch.full_like(values, inf)).min(dim=-1).values


def _kl(values: Tensor, rho: Tensor, w: Tensor) -> Tensor:
    """KL worst case: bisection for the tilt beta with KL(q_beta || p_hat) = rho, then the dual.

    The minimiser of the primal is the exponential tilt q_beta proportional to p_hat exp(-beta V),
    whose KL to p_hat increases monotonically in beta from 0 to -log p_hat(argmin V); beta = 1/alpha
    at the dual optimum. When rho exceeds that limit the answer is min V (alpha -> 0), which the
    bisection reaches at the top of its bracket.
    """
    out_dtype = values.dtype
    v = values.double()
    wd = w.double()
    rho_d = rho.double()
    log_w = wd.log()  # -inf for zero-weight atoms: they never receive mass
    pos = wd > 0
    with torch.no_grad():
        v_min = _support_min(v, wd)
        v_max = torch.where(pos, v, torch.full_like(v, -math.inf)).max(dim=-1).values
        scale = (v_max - v_min).clamp_min(1e-300)  # all-equal rows: u == 0, answer v_min
        u = torch.where(pos, (v - v_min.unsqueeze(-1)) / scale.unsqueeze(-1), torch.zeros_like(v))
        lo = torch.full_like(v_min, _KL_LOG_BETA_LO)
        hi = torch.full_like(v_min, _KL_LOG_BETA_HI)
        for _ in range(_KL_BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            beta = mid.exp().unsqueeze(-1)
            logits = log_w - beta * u
            log_z = torch.logsumexp(logits, dim=-1)
            q = (logits - log_z.unsqueeze(-1)).exp()
            kl = -(beta.squeeze(-1)) * (q * u).sum(-1) - log_z
            below = kl < rho_d
            lo = torch.where(below, mid, lo)
            hi = torch.where(below, hi, mid)
        alpha = scale / lo.exp()  # alpha* in value units (lo: the feasible side of the root)
    # Dual value at fixed alpha*; its gradient in v is the tilted law q (envelope theorem).
    v_min_g = _support_min(v, wd)
    a = alpha.unsqueeze(-1)
    shifted = torch.where(pos, (v - v_min_g.unsqueeze(-1)) / a, torch.zeros_like(v))
    lse = torch.logsumexp(log_w - shifted, dim=-1)
    dual = v_min_g - alpha * lse - alpha * rho_d
    return dual.to(out_dtype)


def _chi2(values: Tensor, rho: Tensor, w: Tensor) -> Tensor:
    """Chi-square worst case: exact maximiser of the concave dual f(eta), found piece by piece.

    With atoms sorted ascending and A_k the k lowest, on the piece where exactly A_k lies below eta,
    f'(eta) = 0 reads (W eta - M1)^2 c^2 = W eta^2 - 2 M1 eta + M2 (W, M1, M2 the weighted mass,
    first and second moments of A_k), whose admissible root is
    eta_k = M1 / W + sqrt((W M2 - M1^2) / (W - 1/c^2)) / (c W) when W > 1/c^2.
    The true maximiser is one of the eta_k (or eta = min V when c^2 p_hat(min) >= 1), so the maximum
    of f over these K + 1 candidates is the exact dual value. f(eta_k) comes from the same prefix
    moments, located by a binary search, so the cost is O(K log K) per row.
    """
    out_dtype = values.dtype
    v = values.double()
    wd = w.double()
    rho_d = rho.double()
    c2 = 1.0 + 2.0 * rho_d
    c = c2.sqrt()
    with torch.no_grad():
        v_min = _support_min(v, wd)
        u = v - v_min.unsqueeze(-1)  # shift invariance: f(eta; v) = v_min + f(eta - v_min; u)
        u_sorted, order = u.sort(dim=-1)
        w_sorted = wd.gather(-1, order)
        big_w = w_sorted.cumsum(-1)
        m1 = (w_sorted * u_sorted).cumsum(-1)
        m2 = (w_sorted * u_sorted.square()).cumsum(-1)
        a = big_w - 1.0 / c2.unsqueeze(-1)
        valid = (a > 0) & (big_w > 0)
        safe_w = torch.where(valid, big_w, torch.ones_like(big_w))
        safe_a = torch.where(valid, a, torch.ones_like(a))
        spread = (big_w * m2 - m1.square()).clamp_min(0.0)  # weighted variance * W^2, >= 0 exactly
        eta_k = m1 / safe_w + (spread / safe_a).sqrt() / (c.unsqueeze(-1) * safe_w)
        eta_k = torch.where(valid, eta_k, torch.zeros_like(eta_k))  # eta = 0 <-> eta = min V
        # f at every candidate, in O(K log K): with j = #atoms below eta_k,
        # S(eta_k) = sum_{i <= j} w_i (eta_k - u_i)^2 = W_j eta_k^2 - 2 M1_j eta_k + M2_j.
        j = torch.searchsorted(u_sorted.contiguous(), eta_k.contiguous())
        zero = torch.zeros_like(big_w[..., :1])
        w_j = torch.cat([zero, big_w], -1).gather(-1, j)
        m1_j = torch.cat([zero, m1], -1).gather(-1, j)
        m2_j = torch.cat([zero, m2], -1).gather(-1, j)
        s_k = (w_j * eta_k.square() - 2.0 * m1_j * eta_k + m2_j).clamp_min(0.0)
        f_k = eta_k - c.unsqueeze(-1) * s_k.sqrt()
        f_k = torch.where(valid, f_k, torch.full_like(f_k, -math.inf))
        best = f_k.argmax(dim=-1, keepdim=True)
        best_f = f_k.gather(-1, best).squeeze(-1)
        eta_star = eta_k.gather(-1, best).squeeze(-1)
        s_star = s_k.gather(-1, best).squeeze(-1)
        use_min = ~(best_f > 0.0) | ~(s_star > 0.0)  # f(0) = 0 is the min-V candidate
        eta_star = eta_star + v_min  # back to value units
    # Dual value at fixed eta*; its gradient in v is p*_i = c w_i (eta* - v_i)_+ / sqrt(S).
    s = (wd * (eta_star.unsqueeze(-1) - v).clamp_min(0.0).square()).sum(-1)
    safe_s = torch.where(use_min, torch.ones_like(s), s)
    dual = eta_star - c * safe_s.sqrt()
    result = torch.where(use_min, _support_min(v, wd), dual)
    return result.to(out_dtype)
