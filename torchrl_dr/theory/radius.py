"""Uncertainty-calibrated radius rho of the uncertainty set, from the GP posterior.

Beyond the paper. The nominal transition law is Gaussian, P_f(s, a) = N(f(s, a), Sigma) with
Sigma = diag(sigma_l^2), and the learned one is P_hat(s, a) = N(mu_n(s, a), Sigma). For two
Gaussians with the same covariance, with the whitened mean gap
e(s, a)^2 = sum_l (f_l(s, a) - mu_{n,l}(s, a))^2 / sigma_l^2,

    KL(P_f || P_hat)   = e^2 / 2,
    chi2(P_f || P_hat) = (exp(e^2) - 1) / 2     (the 1/2 Pearson chi^2 the duals use),
    TV(P_f, P_hat)     = 2 Phi(e / 2) - 1       (1/2 L1).

All three grow with e. Under the confidence bound |f_l - mu_{n,l}| <= beta sigma_{n,l}(s, a)
(for every output l, with probability 1 - delta), e^2 <= beta^2 sum_l sigma_{n,l}^2 / sigma_l^2,
so the radius

    rho(s, a) = D(beta^2 ||sigma_n(s, a) / sigma||^2)      (KL: beta^2 ||sigma_n||^2 / (2 sigma^2))

makes the uncertainty set {p : D(p || P_hat(s, a)) <= rho(s, a)} contain the true nominal
law P_f(s, a). Offered per (s, a) (:meth:`CalibratedRadius.__call__`) or as one global value
(:meth:`CalibratedRadius.global_radius`, a max or quantile over states and actions).

Choices of beta:
* :func:`bayesian_beta`: f drawn from the GP prior. Then (f_l - mu_{n,l}) / sigma_{n,l} ~ N(0, 1)
  a posteriori, and Phi^{-1}(1 - delta / (2d)) bounds all d outputs at one (s, a) with
  probability 1 - delta (union bound). The practical choice.
* :func:`torchrl_dr.theory.bounds.beta_fixed` / :func:`~torchrl_dr.theory.bounds.beta_n`: the
  frequentist RKHS bounds of the paper (valid for ||f||_k <= B, far more conservative).

Note: the K-sample robust duals replace P_hat by K atoms; the radius calibrates the
continuous law, the K-atom set is its empirical version.

Glossary (code name -> paper symbol):
    posterior_var: sigma_n^2(s, a, l) (latent, without noise), [..., d].
    noise_var: sigma_l^2, the transition-noise variance (same units as posterior_var).
    beta: beta, the confidence multiplier.
    rho: radius rho(s, a) of the uncertainty set.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import torch

from torchrl_dr.registry import DIVERGENCES

__all__ = [
    "gaussian_divergence",
    "calibrated_radius",
    "bayesian_beta",
    "radius_coverage",
    "CalibratedRadius",
    "RADIUS_DIVERGENCES",
    "RADIUS_RULES",
    "RadiusChoice",
    "choose_radius",
    "price_of_robustness",
]

#: the divergences a calibrated radius exists for: every registered one.
RADIUS_DIVERGENCES = DIVERGENCES
Divergence = Literal["kl", "chi2", "tv"]


def _check_divergence(divergence: str) -> None:
    if divergence not in RADIUS_DIVERGENCES:
        raise ValueError(f"divergence must be one of {RADIUS_DIVERGENCES}, got {divergence!r}")


def _noise(noise_var: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
    if isinstance(noise_var, torch.Tensor) and noise_var.device != like.device:
        raise ValueError(f"noise_var is on {noise_var.device}, the posterior variance / means on {like.device}; "
                         "expected both on one device")
    nv = torch.as_tensor(noise_var, dtype=like.dtype, device=like.device)
    if not torch.isfinite(nv).all() or (nv <= 0).any():
        raise ValueError(f"noise_var must be finite and > 0 (transition noise sigma^2), got {nv.tolist()}")
    return nv


def _divergence_of_sq(e2: torch.Tensor, divergence: str) -> torch.Tensor:
    if divergence == "kl":
        return 0.5 * e2
    if divergence == "chi2":
        return 0.5 * torch.expm1(e2)
    return torch.erf(torch.sqrt(e2) / (2.0 * math.sqrt(2.0)))  # 2 Phi(e / 2) - 1


def gaussian_divergence(
    mean_p: torch.Tensor, mean_q: torch.Tensor, noise_var: torch.Tensor | float, divergence: Divergence = "kl"
) -> torch.Tensor:
    """D(N(mean_p, Sigma) || N(mean_q, Sigma)) for a shared diagonal covariance Sigma.

    Args:
        mean_p: mean of P, [..., d] (e.g. the true f(s, a)).
        mean_q: mean of Q, [..., d] (e.g. the learned mu_n(s, a)).
        noise_var: the diagonal of Sigma, scalar or [d], > 0.
        divergence: ``"kl"``, ``"chi2"`` (1/2 Pearson) or ``"tv"`` (1/2 L1).

    Returns:
        The divergence, shape [...].
    """
    _check_divergence(divergence)
    if mean_p.device != mean_q.device:
        raise ValueError(f"mean_p is on {mean_p.device}, mean_q on {mean_q.device}; expected both on one device")
    if mean_p.shape[-1:] != mean_q.shape[-1:]:
        raise ValueError(f"mean_p and mean_q need the same trailing dim, got {tuple(mean_p.shape)}, {tuple(mean_q.shape)}")
    if not (torch.isfinite(mean_p).all() and torch.isfinite(mean_q).all()):
        raise ValueError("mean_p / mean_q contain NaN or inf")
    nv = _noise(noise_var, mean_p)
    e2 = ((mean_p - mean_q) ** 2 / nv).sum(-1)
    return _divergence_of_sq(e2, divergence)


def calibrated_radius(
    posterior_var: torch.Tensor,
    noise_var: torch.Tensor | float,
    beta: float,
    divergence: Divergence = "kl",
) -> torch.Tensor:
    """rho(s, a) = D at the whitened gap e^2 = beta^2 sum_l sigma_{n,l}^2 / sigma_l^2.

    For ``"kl"`` this is beta^2 ||sigma_n(s, a)||^2 / (2 sigma^2) (equal noise on every output).

    Args:
        posterior_var: sigma_n^2(s, a, l), [..., d], >= 0.
        noise_var: sigma_l^2, scalar or [d], > 0, in the units of ``posterior_var``.
        beta: confidence multiplier beta > 0.
        divergence: ``"kl"``, ``"chi2"`` or ``"tv"``.

    Returns:
        rho(s, a), shape [...]. For ``"tv"`` it lies in [0, 1).
    """
    _check_divergence(divergence)
    if not isinstance(posterior_var, torch.Tensor) or posterior_var.ndim < 1:
        raise ValueError("posterior_var must be a tensor of shape [..., d]")
    if not torch.isfinite(posterior_var).all() or (posterior_var < 0).any():
        raise ValueError("posterior_var must be finite and >= 0")
    if not math.isfinite(beta) or beta <= 0:
        raise ValueError(f"beta must be finite and > 0, got {beta!r}")
    nv = _noise(noise_var, posterior_var)
    e2 = beta**2 * (posterior_var / nv).sum(-1)
    return _divergence_of_sq(e2, divergence)


def bayesian_beta(delta: float, num_outputs: int) -> float:
    """beta = Phi^{-1}(1 - delta / (2 d)): all d outputs within beta sigma_n w.p. >= 1 - delta.

    Valid when f is a draw from the GP prior (then f_l - mu_{n,l} ~ N(0, sigma_{n,l}^2)
    a posteriori, independently over outputs); the union bound makes it hold jointly.

    Args:
        delta: failure probability delta in (0, 1).
        num_outputs: d >= 1.

    Returns:
        beta.
    """
    if not math.isfinite(delta) or not 0.0 < delta < 1.0:
        raise ValueError(f"delta must lie in (0, 1), got {delta!r}")
    if num_outputs < 1:
        raise ValueError(f"num_outputs must be >= 1, got {num_outputs}")
    p = torch.tensor(1.0 - delta / (2.0 * num_outputs), dtype=torch.float64)
    return float(torch.special.ndtri(p))


def radius_coverage(
    true_mean: torch.Tensor,
    model_mean: torch.Tensor,
    noise_var: torch.Tensor | float,
    rho: torch.Tensor | float,
    divergence: Divergence = "kl",
) -> float:
    """Fraction of points where the true law lies in the set: D(P_f || P_hat) <= rho.

    Args:
        true_mean: f(s, a), [..., d].
        model_mean: mu_n(s, a), [..., d].
        noise_var: sigma_l^2, scalar or [d].
        rho: radius, scalar or [...].
        divergence: ``"kl"``, ``"chi2"`` or ``"tv"``.

    Returns:
        The empirical coverage in [0, 1].

    Raises:
        ValueError: NaN/inf means, a bad ``noise_var``, or a ``rho`` that is NaN, negative or
            does not broadcast to the batch shape.
    """
    d = gaussian_divergence(true_mean, model_mean, noise_var, divergence)
    if isinstance(rho, torch.Tensor) and rho.ndim > 0 and rho.device != d.device:
        raise ValueError(f"rho is on {rho.device}, the means on {d.device}; expected a per-point rho on their device")
    rho_t = torch.as_tensor(rho, dtype=d.dtype, device=d.device)
    if torch.isnan(rho_t).any() or bool((rho_t < 0).any()):
        raise ValueError(f"rho must be >= 0 (and not NaN), got values in [{rho_t.min().item()}, {rho_t.max().item()}]")
    try:
        torch.broadcast_shapes(rho_t.shape, d.shape)
    except RuntimeError as err:
        raise ValueError(f"rho of shape {tuple(rho_t.shape)} does not broadcast to the batch shape {tuple(d.shape)}") from err
    return float((d <= rho_t).to(torch.float64).mean())


class _Posterior(Protocol):
    state_dim: int
    noise_std: torch.Tensor

    def normalize_input(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor: ...

    def posterior(self, x: torch.Tensor, return_var: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]: ...


class CalibratedRadius:
    """The calibrated radius rho(s, a) of a learned GP dynamics model.

    Works with :class:`torchrl_dr.models.GPDynamicsModel` (or anything with its
    ``normalize_input`` / ``posterior`` / ``noise_std``): the posterior variance and the noise
    are both in normalised delta units, so the ratio sigma_n^2 / sigma^2 is unit free.

    Args:
        model: the GP world model (mu_n, sigma_n).
        beta: confidence multiplier (e.g. :func:`bayesian_beta`).
        divergence: ``"kl"``, ``"chi2"`` or ``"tv"``.
        noise_std: transition-noise std sigma_l in normalised units; default the GP's own noise
            std (the nominal model the paper samples from, N(mu_n, sigma^2 I)).

    Example:
        >>> rho = CalibratedRadius(gp, bayesian_beta(0.05, gp.state_dim))
        >>> rho(states, actions)            # per (s, a)            # doctest: +SKIP
        >>> rho.global_radius(states, actions, quantile=1.0)         # doctest: +SKIP
    """

    def __init__(self, model: _Posterior, beta: float, divergence: Divergence = "kl",
                 noise_std: torch.Tensor | float | None = None) -> None:
        _check_divergence(divergence)
        if not math.isfinite(beta) or beta <= 0:
            raise ValueError(f"beta must be finite and > 0, got {beta!r}")
        self.model = model
        self.beta = float(beta)
        self.divergence = divergence
        std = model.noise_std if noise_std is None else torch.as_tensor(noise_std, dtype=torch.float64)
        # sigma^2 is a setting of the rule: it lives on the model's device (where rho(s, a) is computed)
        self.noise_var = torch.as_tensor(std, dtype=torch.float64).to(model.noise_std.device) ** 2
        if not torch.isfinite(self.noise_var).all() or (self.noise_var <= 0).any():
            raise ValueError(f"noise_std must be finite and > 0 to calibrate a radius, got {std}")

    @torch.no_grad()
    def __call__(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """rho(s, a) for a batch, shape [...] (float64)."""
        x = self.model.normalize_input(state, action)
        _, var = self.model.posterior(x, return_var=True)
        return calibrated_radius(var, self.noise_var, self.beta, self.divergence)

    @torch.no_grad()
    def global_radius(self, state: torch.Tensor, action: torch.Tensor, quantile: float = 1.0) -> float:
        """One global rho: the ``quantile`` of rho(s, a) over the given (s, a) (1.0 = max).

        Args:
            state: states [N, ds] where the set must hold (e.g. a uniform pool or the data).
            action: actions [N, da].
            quantile: in (0, 1]; 1 gives the max (covers every given (s, a)).

        Returns:
            rho as a float.
        """
        if not 0.0 < quantile <= 1.0:
            raise ValueError(f"quantile must lie in (0, 1], got {quantile!r}")
        r = self(state, action).reshape(-1)
        return float(r.max()) if quantile == 1.0 else float(torch.quantile(r, quantile))


def price_of_robustness(nominal_return: float, returns: Mapping[float, float], fraction: float) -> tuple[float, float]:
    """The "price of robustness" rule: the largest radius whose return stays within a fraction.

    Keeps the largest rho with R(rho) >= R(0) - fraction * |R(0)|, where the returns are measured on
    the learned model f_hat (no true-environment query). When no radius keeps the price, the
    smallest radius is returned.

    Args:
        nominal_return: R(0), the return of the non-robust (rho -> 0) solution.
        returns: rho -> R(rho) for every candidate radius (at least one).
        fraction: allowed relative loss (>= 0; 0.2 = 20 %).

    Returns:
        ``(rho, threshold)``: the chosen radius and R(0) - fraction * |R(0)|.

    Raises:
        ValueError: no candidate, a negative or non-finite fraction, or a non-finite return.
    """
    if len(returns) == 0:
        raise ValueError("price_of_robustness needs at least one candidate radius")
    if not (math.isfinite(fraction) and fraction >= 0.0):
        raise ValueError(f"fraction must be finite and >= 0, got {fraction!r}")
    bad = {r: v for r, v in [(None, nominal_return), *returns.items()] if not math.isfinite(float(v))}
    if bad:
        raise ValueError(f"returns must be finite, got {bad} (None: the nominal return)")
    threshold = float(nominal_return) - float(fraction) * abs(float(nominal_return))
    radii = sorted(float(r) for r in returns)
    kept = [r for r in radii if float(returns[r]) >= threshold]
    return (kept[-1] if kept else radii[0]), threshold


#: the rules that choose the uncertainty set's radius with no true-environment query (``radius_rule`` of
#: the offline methods and the planners): ``fixed`` (the configured rho), ``calibrated`` (a per-(s, a)
#: radius :class:`CalibratedRadius` of the GP posterior) and ``price`` (:func:`price_of_robustness` over a
#: grid of radii, the returns measured on the learned model).
RADIUS_RULES = ("fixed", "calibrated", "price")


@dataclass(frozen=True)
class RadiusChoice:
    """What :func:`choose_radius` chose.

    Attributes:
        rule: the rule that chose it.
        rho: the global radius (``fixed``, ``price``), or None (``calibrated``: rho(s, a) per transition).
        fitted: under ``price``, what ``fit_candidate`` returned for the chosen radius; else None.
        nominal_return: under ``price``, R(0); else None.
        threshold: under ``price``, R(0) - fraction |R(0)|; else None.
        returns: under ``price``, rho -> R(rho) of every candidate; else empty.
    """

    rule: str
    rho: float | None
    fitted: Any = None
    nominal_return: float | None = None
    threshold: float | None = None
    returns: Mapping[float, float] = field(default_factory=dict)


def choose_radius(rule: str, rho: float | None = None, radius_grid: Sequence[float] = (), price_fraction: float = 0.0,
                  fit_nominal: Callable[[], float] | None = None,
                  fit_candidate: Callable[[float], tuple[Any, float]] | None = None) -> RadiusChoice:
    """Chooses the uncertainty set's radius by ``rule``: the one implementation the offline methods and
    the planners share.

    Under ``price`` the callbacks are called in this order: ``fit_nominal()`` (fits the non-robust
    solution, returns R(0) on the learned model), then ``fit_candidate(rho)`` for each radius of the
    grid in increasing order (fits the robust solution at rho, returns it and R(rho)); the chosen
    radius is :func:`price_of_robustness`'s.

    Args:
        rule: one of :data:`RADIUS_RULES`.
        rho: the configured radius (``fixed``).
        radius_grid: the candidate radii (``price``; at least one).
        price_fraction: the allowed relative loss of return (``price``).
        fit_nominal, fit_candidate: the fits (``price`` only).

    Returns:
        The :class:`RadiusChoice`.

    Raises:
        ValueError: an unknown rule, or ``price`` without its grid or callbacks.
    """
    if rule not in RADIUS_RULES:
        raise ValueError(f"radius_rule={rule!r} is not valid; expected one of {list(RADIUS_RULES)}")
    if rule == "fixed":
        return RadiusChoice("fixed", None if rho is None else float(rho))
    if rule == "calibrated":
        return RadiusChoice("calibrated", None)
    if fit_nominal is None or fit_candidate is None or len(radius_grid) == 0:
        raise ValueError("radius_rule='price' needs a non-empty radius_grid, fit_nominal and fit_candidate")
    r0 = fit_nominal()
    returns: dict[float, float] = {}
    fitted: dict[float, Any] = {}
    for r in sorted(float(x) for x in radius_grid):
        fitted[r], returns[r] = fit_candidate(r)
    chosen, threshold = price_of_robustness(r0, returns, float(price_fraction))
    return RadiusChoice("price", chosen, fitted[chosen], r0, threshold, returns)
