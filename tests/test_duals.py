"""worst_case_expectation against scipy primal solves, primal certificates and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import linprog, minimize
from scipy.special import log_softmax, logsumexp, softmax

from torchrl_dr.objectives import worst_case_expectation
from torchrl_dr.registry import DIVERGENCES

KS = (2, 3, 5, 10, 20, 50)
RHOS = {"tv": (0.01, 0.1, 0.3, 0.7, 1.0), "kl": (0.01, 0.1, 0.5, 1.0, 2.0), "chi2": (0.01, 0.1, 0.5, 1.0, 4.0)}


def _primal_tv(v: np.ndarray, w: np.ndarray, rho: float) -> float:
    """LP: p = w + d+ - d-, sum(d+ - d-) = 0, 1/2 sum(d+ + d-) <= rho, p >= 0."""
    k = len(v)
    c = np.concatenate([v, -v])
    a_eq = np.concatenate([np.ones(k), -np.ones(k)])[None]
    a_ub = np.vstack([np.full((1, 2 * k), 0.5), np.concatenate([-np.eye(k), np.eye(k)], 1)])
    b_ub = np.concatenate([[rho], w])
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=[0.0], bounds=(0, None), method="highs")
    assert res.status == 0
    return float(v @ w + res.fun)


def _primal_kl(v: np.ndarray, w: np.ndarray, rho: float) -> float:
    """Best feasible SLSQP solution over two parametrisations of p, plus the vertex e_argmin.

    (a) y = log p with the equality logsumexp(y) = 0, (b) p = softmax(x). Every candidate is a
    feasible primal point, so the minimum over them is an upper bound that SLSQP drives to the
    optimum; the point mass on argmin v is feasible when -log w_argmin <= rho.
    """
    log_w = np.log(w)
    candidates = []

    def kl_y(y):
        return float(np.sum(np.exp(y) * (y - log_w)))

    res = minimize(
        lambda y: np.exp(y) @ v,
        log_w.copy(),
        jac=lambda y: np.exp(y) * v,
        method="SLSQP",
        constraints=[
            {"type": "eq", "fun": lambda y: logsumexp(y), "jac": lambda y: softmax(y)},
            {"type": "ineq", "fun": lambda y: rho - kl_y(y), "jac": lambda y: -np.exp(y) * (y - log_w + 1)},
        ],
        options={"ftol": 1e-16, "maxiter": 5000},
    )
    if kl_y(res.x) <= rho + 1e-9 and abs(logsumexp(res.x)) < 1e-9:
        candidates.append(float(res.fun))

    def kl_x(x):
        lp = log_softmax(x)
        return float(np.sum(np.exp(lp) * (lp - log_w)))

    def kl_x_jac(x):
        lp = log_softmax(x)
        p = np.exp(lp)
        g = lp - log_w + 1.0
        return p * (g - p @ g)

    res = minimize(
        lambda x: softmax(x) @ v,
        log_w.copy(),
        jac=lambda x: (lambda p: p * (v - p @ v))(softmax(x)),
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: rho - kl_x(x), "jac": lambda x: -kl_x_jac(x)}],
        options={"ftol": 1e-16, "maxiter": 5000},
    )
    if kl_x(res.x) <= rho + 1e-9:
        candidates.append(float(res.fun))
    i = int(np.argmin(v))
    if -math.log(w[i]) <= rho:
        candidates.append(float(v[i]))
    assert candidates, "no feasible scipy solution"
    return min(candidates)


def _primal_chi2(v: np.ndarray, w: np.ndarray, rho: float) -> float:
    k = len(v)

    def con(p):
        return rho - 0.5 * np.sum((p - w) ** 2 / w)

    res = minimize(
        lambda p: p @ v,
        w.copy(),
        jac=lambda p: v,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * k,
        constraints=[
            {"type": "eq", "fun": lambda p: p.sum() - 1.0, "jac": lambda p: np.ones(k)},
            {"type": "ineq", "fun": con, "jac": lambda p: -(p - w) / w},
        ],
        options={"ftol": 1e-16, "maxiter": 5000},
    )
    assert con(res.x) >= -1e-8
    return float(res.fun)


PRIMAL = {"tv": _primal_tv, "kl": _primal_kl, "chi2": _primal_chi2}


def _divergence(p: torch.Tensor, w: torch.Tensor, divergence: str) -> torch.Tensor:
    if divergence == "tv":
        return 0.5 * (p - w).abs().sum(-1)
    if divergence == "kl":
        return torch.where(p > 0, p * torch.log(p / w), torch.zeros_like(p)).sum(-1)
    return 0.5 * ((p - w) ** 2 / w).sum(-1)


@pytest.mark.parametrize("divergence", DIVERGENCES)
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_matches_scipy_primal(divergence: str) -> None:
    rng = np.random.default_rng(1234)
    worst = 0.0
    for k in KS:
        for rho in RHOS[divergence]:
            for uniform in (True, False):
                v = rng.uniform(0.0, 1.0, k)
                w = np.full(k, 1.0 / k) if uniform else rng.dirichlet(np.full(k, 2.0))
                ours = worst_case_expectation(
                    torch.tensor(v), rho, divergence, None if uniform else torch.tensor(w)
                ).item()
                ref = PRIMAL[divergence](v, w, rho)
                worst = max(worst, abs(ours - ref))
                assert abs(ours - ref) <= 1e-5, (divergence, k, rho, uniform, ours, ref)
    assert worst <= 1e-5


@pytest.mark.parametrize("divergence", DIVERGENCES)
def test_gradient_is_a_primal_certificate(divergence: str) -> None:
    """d value / d V = p*: a feasible distribution whose expectation equals the dual value."""
    g = torch.Generator().manual_seed(7)
    for k in KS:
        for rho in RHOS[divergence]:
            v = (torch.rand(6, k, generator=g, dtype=torch.float64) * 10).requires_grad_(True)
            w = torch.distributions.Dirichlet(torch.ones(k, dtype=torch.float64)).sample((6,))
            value = worst_case_expectation(v, rho, divergence, w)
            (p,) = torch.autograd.grad(value.sum(), v)
            assert (p >= -1e-12).all()
            torch.testing.assert_close(p.sum(-1), torch.ones(6, dtype=torch.float64), atol=1e-9, rtol=0)
            assert (_divergence(p, w, divergence) <= rho + 1e-8).all()
            torch.testing.assert_close((p * v).sum(-1), value.detach(), atol=1e-8, rtol=0)


@pytest.mark.parametrize("divergence", DIVERGENCES)
def test_large_k_certificate_with_ties(divergence: str) -> None:
    """K = 400 atoms, many exact ties (values on a coarse grid): still a feasible optimal p*."""
    g = torch.Generator().manual_seed(21)
    v = (torch.randint(0, 30, (3, 400), generator=g).double() / 3).requires_grad_(True)
    for rho in (0.05, 0.7):
        value = worst_case_expectation(v, rho, divergence)
        (p,) = torch.autograd.grad(value.sum(), v)
        w = torch.full_like(p, 1 / 400)
        assert (p >= -1e-12).all() and (_divergence(p, w, divergence) <= rho + 1e-8).all()
        torch.testing.assert_close(p.sum(-1), torch.ones(3, dtype=torch.float64), atol=1e-9, rtol=0)
        torch.testing.assert_close((p * v).sum(-1), value.detach(), atol=1e-8, rtol=0)


@pytest.mark.parametrize("divergence", DIVERGENCES)
def test_small_rho_gives_mean_and_bounds(divergence: str) -> None:
    g = torch.Generator().manual_seed(3)
    v = torch.rand(50, 16, generator=g, dtype=torch.float64)
    mean = v.mean(-1)
    small = worst_case_expectation(v, 1e-12, divergence)
    torch.testing.assert_close(small, mean, atol=1e-5, rtol=0)
    if divergence != "tv":
        # Both smooth divergences are locally chi-square: mean - value ~ sqrt(2 rho Var).
        rho = 1e-8
        std = v.var(-1, unbiased=False).sqrt()
        ratio = (mean - worst_case_expectation(v, rho, divergence)) / (math.sqrt(2 * rho) * std)
        torch.testing.assert_close(ratio, torch.ones_like(ratio), atol=1e-3, rtol=0)
    v = v * 100
    mean = v.mean(-1)
    for rho in RHOS[divergence]:
        val = worst_case_expectation(v, rho, divergence)
        assert (val >= v.min(-1).values - 1e-9).all()
        assert (val <= mean + 1e-9).all()


@pytest.mark.parametrize("divergence", DIVERGENCES)
def test_monotone_non_increasing_in_rho(divergence: str) -> None:
    g = torch.Generator().manual_seed(11)
    v = torch.rand(40, 12, generator=g, dtype=torch.float64)
    hi = 1.0 if divergence == "tv" else 10.0
    rhos = torch.linspace(1e-4, hi, 60, dtype=torch.float64)
    vals = torch.stack([worst_case_expectation(v, r.item(), divergence) for r in rhos])
    assert (vals[1:] - vals[:-1] <= 1e-12).all()


def test_closed_forms() -> None:
    v = torch.tensor([[1.0, 3.0]], dtype=torch.float64)
    # TV, two equal atoms: move rho from 3 to 1.
    assert worst_case_expectation(v, 0.25, "tv").item() == pytest.approx(0.25 * 3 + 0.75 * 1)
    assert worst_case_expectation(v, 1.0, "tv").item() == pytest.approx(1.0)
    # KL: rho >= -log(1/2) reaches the point mass on the minimum.
    assert worst_case_expectation(v, math.log(2) + 1e-3, "kl").item() == pytest.approx(1.0, abs=1e-9)
    # chi2: rho >= (1 - w_min) / (2 w_min) = 1/2 reaches the minimum; below it stays above.
    assert worst_case_expectation(v, 0.5, "chi2").item() == pytest.approx(1.0, abs=1e-12)
    assert worst_case_expectation(v, 0.4, "chi2").item() > 1.0 + 1e-3
    # chi2 with K = 2, rho < 1/2: p = (1/2 + t, 1/2 - t) with t^2 * 2 = rho.
    t = math.sqrt(0.4 / 2)
    assert worst_case_expectation(v, 0.4, "chi2").item() == pytest.approx((0.5 + t) * 1 + (0.5 - t) * 3)


@pytest.mark.parametrize("divergence", DIVERGENCES)
def test_batched_equals_rowwise_and_tensor_rho(divergence: str) -> None:
    g = torch.Generator().manual_seed(5)
    v = torch.rand(3, 4, 9, generator=g, dtype=torch.float64)
    rho = torch.rand(3, 4, generator=g, dtype=torch.float64) * 0.9 + 0.05
    batched = worst_case_expectation(v, rho, divergence)
    assert batched.shape == (3, 4)
    for i in range(3):
        for j in range(4):
            row = worst_case_expectation(v[i, j], rho[i, j].item(), divergence)
            torch.testing.assert_close(batched[i, j], row, atol=1e-12, rtol=0)


@pytest.mark.parametrize("divergence", DIVERGENCES)
def test_gradcheck_and_float32(divergence: str) -> None:
    g = torch.Generator().manual_seed(9)
    v = torch.rand(4, 7, generator=g, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: worst_case_expectation(x, 0.3, divergence), (v,), atol=1e-6)
    v32 = v.detach().float() * 50
    out32 = worst_case_expectation(v32, 0.3, divergence)
    assert out32.dtype == torch.float32
    torch.testing.assert_close(
        out32.double(), worst_case_expectation(v32.double(), 0.3, divergence), atol=1e-4, rtol=0
    )


def test_zero_weight_atoms() -> None:
    v = torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64)
    w = torch.tensor([0.0, 0.5, 0.5, 0.0], dtype=torch.float64)
    # KL / chi2 need p << p_hat: zero-weight atoms get no mass, the support minimum is 1.
    assert worst_case_expectation(v, 50.0, "kl", w).item() == pytest.approx(1.0, abs=1e-9)
    assert worst_case_expectation(v, 50.0, "chi2", w).item() == pytest.approx(1.0, abs=1e-12)
    # TV may move mass anywhere on the atoms, including the zero-weight minimum.
    assert worst_case_expectation(v, 0.2, "tv", w).item() == pytest.approx(0.5 * 1 + 0.3 * 2 + 0.2 * 0)


def test_bad_inputs_raise() -> None:
    v = torch.rand(3, 5)
    with pytest.raises(ValueError, match="NaN or inf"):
        worst_case_expectation(torch.tensor([1.0, float("nan")]), 0.1, "kl")
    with pytest.raises(ValueError, match="divergence"):
        worst_case_expectation(v, 0.1, "wasserstein")
    for rho in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="rho"):
            worst_case_expectation(v, rho, "tv")
    for rho in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="rho"):
            worst_case_expectation(v, rho, "kl")
    with pytest.raises(ValueError, match="sum to 1"):
        worst_case_expectation(v, 0.1, "chi2", torch.full((3, 5), 0.3))
    with pytest.raises(ValueError, match="non-negative"):
        worst_case_expectation(v, 0.1, "chi2", torch.tensor([1.5, -0.5, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="broadcast"):
        worst_case_expectation(v, 0.1, "tv", torch.full((4,), 0.25))
    with pytest.raises(ValueError, match="broadcast"):
        worst_case_expectation(v, torch.full((4,), 0.1), "tv")
    with pytest.raises(ValueError, match="shape"):
        worst_case_expectation(torch.tensor(1.0), 0.1, "tv")


def test_check_rho_names_the_range():
    from torchrl_dr.objectives.functional import check_rho

    assert float(check_rho(1.0, "tv")) == 1.0
    assert float(check_rho(7.5, "kl")) == 7.5
    for bad, div in ((1.5, "tv"), (0.0, "chi2"), (float("nan"), "kl"), (float("inf"), "kl"), (-0.1, "tv")):
        with pytest.raises(ValueError, match=rf"rho for '{div}' must be finite and lie in"):
            check_rho(bad, div)
    with pytest.raises(ValueError, match=r"got values in \[0.5, 2.0\]"):
        check_rho(torch.tensor([0.5, 2.0]), "tv")
    with pytest.raises(ValueError, match="divergence"):
        check_rho(0.1, "hellinger")
