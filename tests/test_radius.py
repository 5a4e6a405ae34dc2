"""Tests of the uncertainty-calibrated radius (torchrl_dr.theory.radius)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from torchrl_dr.theory.radius import (
    CalibratedRadius,
    bayesian_beta,
    calibrated_radius,
    gaussian_divergence,
    radius_coverage,
)


@pytest.mark.parametrize("gap,sigma", [(0.3, 1.0), (1.7, 0.5), (0.05, 0.2)])
def test_gaussian_divergence_matches_quadrature(gap, sigma):
    p = stats.norm(gap, sigma).pdf
    q = stats.norm(0.0, sigma).pdf
    lo, hi = -12 * sigma, gap + 12 * sigma
    kl = integrate.quad(lambda x: p(x) * (np.log(p(x)) - np.log(q(x))), lo, hi, points=[0, gap])[0]
    chi2 = 0.5 * integrate.quad(lambda x: (p(x) - q(x)) ** 2 / q(x), lo, hi, points=[0, gap])[0]
    tv = 0.5 * integrate.quad(lambda x: abs(p(x) - q(x)), lo, hi, points=[0, gap / 2, gap])[0]
    a, b = torch.tensor([gap], dtype=torch.float64), torch.zeros(1, dtype=torch.float64)
    for div, ref in (("kl", kl), ("chi2", chi2), ("tv", tv)):
        assert float(gaussian_divergence(a, b, sigma**2, div)) == pytest.approx(ref, rel=1e-6, abs=1e-10)


def test_gaussian_divergence_multivariate_kl_is_sum_of_whitened_gaps():
    a = torch.tensor([[1.0, 2.0], [0.0, 0.0]], dtype=torch.float64)
    b = torch.tensor([[0.0, 0.0], [0.5, -0.5]], dtype=torch.float64)
    nv = torch.tensor([0.5, 2.0], dtype=torch.float64)
    expected = torch.tensor([0.5 * (1 / 0.5 + 4 / 2.0), 0.5 * (0.25 / 0.5 + 0.25 / 2.0)], dtype=torch.float64)
    assert torch.allclose(gaussian_divergence(a, b, nv, "kl"), expected)


def test_calibrated_radius_hand_values():
    var = torch.tensor([0.04, 0.01], dtype=torch.float64)
    # e^2 = beta^2 sum var / noise = 4 * (4 + 1) = 20
    assert float(calibrated_radius(var, 0.01, 2.0, "kl")) == pytest.approx(10.0)
    assert float(calibrated_radius(var, 0.01, 2.0, "chi2")) == pytest.approx(0.5 * math.expm1(20.0))
    assert float(calibrated_radius(var, 0.01, 2.0, "tv")) == pytest.approx(2 * stats.norm.cdf(math.sqrt(20) / 2) - 1)


def test_bayesian_beta():
    assert bayesian_beta(0.05, 1) == pytest.approx(stats.norm.ppf(0.975))
    assert bayesian_beta(0.05, 4) == pytest.approx(stats.norm.ppf(1 - 0.05 / 8))


@pytest.mark.parametrize(
    "call",
    [
        lambda: calibrated_radius(torch.tensor([-1.0]), 0.1, 1.0),
        lambda: calibrated_radius(torch.tensor([1.0]), 0.0, 1.0),
        lambda: calibrated_radius(torch.tensor([1.0]), 0.1, math.nan),
        lambda: calibrated_radius(torch.tensor([1.0]), 0.1, 1.0, "wasserstein"),
        lambda: gaussian_divergence(torch.zeros(2), torch.zeros(3), 1.0),
        lambda: bayesian_beta(1.5, 2),
    ],
)
def test_bad_input_raises(call):
    with pytest.raises(ValueError):
        call()


def _toy_model_and_truth(seed: int):
    """A 2-D-state, 1-D-action system whose delta f is a draw from the GP prior (known f)."""
    from torchrl_dr.models import GPDynamicsModel

    g = torch.Generator().manual_seed(seed)
    model = GPDynamicsModel([-1.0, -1.0], [1.0, 1.0], [-1.0], [1.0],
                            lengthscales=[[0.6, 0.8, 1.0], [1.0, 0.5, 0.7]], signal_std=[0.5, 0.3], noise_std=0.05)
    n_train, n_test = 25, 400
    x = torch.rand(n_train + n_test, 3, generator=g, dtype=torch.float64) * 2 - 1
    k = model.kernel(x, x) + 1e-9 * torch.eye(x.shape[0], dtype=torch.float64)
    chol = torch.linalg.cholesky(k)  # [2, N, N]
    f = (chol @ torch.randn(2, x.shape[0], 1, generator=g, dtype=torch.float64))[..., 0].T  # [N, 2]
    s, a = x[:, :2], x[:, 2:]
    noise = 0.05 * torch.randn(n_train, 2, generator=g, dtype=torch.float64)
    model.add_transitions(s[:n_train], a[:n_train], s[:n_train] + f[:n_train] + noise)
    return model, s[n_train:], a[n_train:], f[n_train:]


@pytest.mark.parametrize("divergence", ["kl", "chi2", "tv"])
def test_calibrated_radius_covers_true_dynamics_on_known_toy(divergence):
    delta = 0.1
    covered, covered_small = [], []
    for seed in range(4):
        model, s, a, f = _toy_model_and_truth(seed)
        x = model.normalize_input(s, a)
        mean, _ = model.posterior(x)
        nv = model.noise_std**2
        rho = CalibratedRadius(model, bayesian_beta(delta, 2), divergence)(s, a)
        covered.append(radius_coverage(f, mean, nv, rho, divergence))
        rho_small = CalibratedRadius(model, 0.3, divergence)(s, a)
        covered_small.append(radius_coverage(f, mean, nv, rho_small, divergence))
    assert np.mean(covered) >= 1 - delta - 0.03  # holds with probability >= 1 - delta per point
    assert np.mean(covered_small) < 0.5  # a too small beta does not cover: the test can fail


def test_global_radius_is_max_or_quantile():
    model, s, a, _ = _toy_model_and_truth(0)
    cr = CalibratedRadius(model, 2.0)
    per = cr(s, a)
    assert cr.global_radius(s, a) == pytest.approx(float(per.max()))
    assert cr.global_radius(s, a, quantile=0.5) == pytest.approx(float(per.quantile(0.5)))
    with pytest.raises(ValueError, match="quantile"):
        cr.global_radius(s, a, quantile=0.0)


def test_radius_coverage_rejects_bad_rho():
    f, m = torch.zeros(5, 2, dtype=torch.float64), torch.full((5, 2), 0.1, dtype=torch.float64)
    assert radius_coverage(f, m, 1.0, 1.0) == 1.0
    with pytest.raises(ValueError, match="rho must be >= 0"):
        radius_coverage(f, m, 1.0, float("nan"))
    with pytest.raises(ValueError, match="rho must be >= 0"):
        radius_coverage(f, m, 1.0, torch.tensor([0.1, -0.1, 0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match="does not broadcast"):
        radius_coverage(f, m, 1.0, torch.ones(3))


def test_choose_radius_is_the_one_rule_of_the_offline_methods_and_the_planners():
    from torchrl_dr.pipeline.config.checks import VALID_CHOICES
    from torchrl_dr.planners import build
    from torchrl_dr.theory.radius import RADIUS_RULES, choose_radius

    assert build.RADIUS_RULES is RADIUS_RULES
    assert VALID_CHOICES["method.radius_rule"] == VALID_CHOICES["planner.radius_rule"] == list(RADIUS_RULES)
    assert choose_radius("fixed", rho=0.3).rho == 0.3 and choose_radius("calibrated").rho is None
    calls = []
    value = {0.05: -10.0, 0.1: -11.0, 0.5: -30.0}

    def fit_nominal():
        calls.append("nominal")
        return -10.0

    def fit_candidate(rho):
        calls.append(rho)
        return f"fit{rho}", value[rho]

    choice = choose_radius("price", radius_grid=[0.5, 0.05, 0.1], price_fraction=0.2, fit_nominal=fit_nominal,
                           fit_candidate=fit_candidate)
    assert calls == ["nominal", 0.05, 0.1, 0.5]  # the nominal fit first, then the radii in increasing order
    assert (choice.rho, choice.fitted, choice.threshold) == (0.1, "fit0.1", -12.0)
    assert list(choice.returns) == [0.05, 0.1, 0.5] and choice.nominal_return == -10.0
    with pytest.raises(ValueError, match="radius_rule='nope' is not valid"):
        choose_radius("nope")
    with pytest.raises(ValueError, match="needs a non-empty radius_grid"):
        choose_radius("price", radius_grid=[], fit_nominal=fit_nominal, fit_candidate=fit_candidate)
