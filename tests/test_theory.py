"""Tests of torchrl_dr.theory: beta_n, Gamma_n (greedy vs brute force), the N formulas, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
import torch

from torchrl_dr.models.kernels import make_ard_rbf_kernel
from torchrl_dr.theory import bounds
from torchrl_dr.theory.information_gain import (
    GREEDY_APPROX_FACTOR,
    InformationGainEstimate,
    greedy_information_gain,
    information_gain_brute_force,
    information_gain_of,
    information_gain_upper_bound,
    uniform_pool,
)
from torchrl_dr.theory.settings import PAPER_SETTINGS, paper_kernels


# ---------------------------------------------------------------- beta_n, by hand
def test_beta_fixed_hand_value():
    # B + sigma / lambda * sqrt(2 log(2 / delta)) = 1 + 10 sqrt(2 log 40)
    assert bounds.beta_fixed(0.05, 1.0, 0.1, 0.01) == pytest.approx(1 + 10 * math.sqrt(2 * math.log(40)))


def test_beta_n_hand_value():
    # n = 4, delta = 0.1, B = sigma = lambda = 1, p = 1, d = 2, C = 1
    inner = 1 + math.sqrt(2 * math.log(2 / (2 * 0.1 / 12)))  # beta(2 delta / 3n)
    size = 3 * 1 * 2 * (1 + 2 * inner) * 4**0.5  # 3 C d (B + sqrt(n) inner)^p n^{p/2}
    expected = 2 + 1 + math.sqrt(2 * math.log(2 * size / 0.1))
    got = bounds.beta_n(4, 0.1, 1.0, 1.0, 1.0, input_dim=1, state_dim=2, disc_constant=1.0)
    assert got == pytest.approx(expected, rel=1e-12)


def test_beta_n_grows_logarithmically_and_handles_huge_n():
    b = [bounds.beta_n(n, 0.05, 1.0, 0.01, 1e-4, 3, 2) for n in (10, 1e3, 1e5, 1e30)]
    assert all(x < y for x, y in zip(b, b[1:]))
    assert math.isfinite(b[-1])
    # beta_n^2 is O(log n): doubling log n at most roughly doubles beta^2
    assert b[2] ** 2 < 2.5 * b[1] ** 2


@pytest.mark.parametrize(
    "kwargs",
    [dict(delta=0.0), dict(delta=1.0), dict(B=-1.0), dict(sigma=math.nan), dict(noise_var=0.0)],
)
def test_beta_bad_input(kwargs):
    args = dict(delta=0.05, B=1.0, sigma=0.01, noise_var=1e-4) | kwargs
    with pytest.raises(ValueError):
        bounds.beta_fixed(**args)


def test_beta_n_bad_n():
    with pytest.raises(ValueError, match="n must"):
        bounds.beta_n(0.5, 0.05, 1.0, 0.01, 1e-4, 3)


# ---------------------------------------------------------------- N formulas, by hand
COMMON = dict(discount=0.9, rho=0.5, epsilon=2.0, sigma=0.5)


def test_tv_rhs_hand_value():
    # (2.5)^2 / 0.25 * 0.81 * c_L * beta^2 d^2 Gamma / (0.1^4 * 4 * 0.25)
    beta, d, gam = 3.0, 2, 7.0
    expected = 2.5**2 / 0.25 * 0.81 * 2 * math.e * 9 * 4 * 7 / (1e-4 * 4 * 0.25)
    assert bounds.tv_rhs(beta, d, gam, **COMMON) == pytest.approx(expected, rel=1e-12)
    # literal statement: constant 1, no c_L, sigma 1
    lit = bounds.tv_rhs(beta, d, gam, **(COMMON | dict(sigma=1.0)), lemma_constant=1.0)
    assert lit == pytest.approx(2.5**2 / 0.25 * 0.81 * 9 * 4 * 7 / (1e-4 * 4), rel=1e-12)


def test_chi2_rhs_hand_value():
    beta, d, gam = 3.0, 2, 7.0
    c = 2.0 / (math.sqrt(2.0) - 1.0)  # (1 + 2 rho) / (sqrt(1 + 2 rho) - 1), rho = 0.5
    expected = 5.0 * c**4 * 0.9**4 * 2 * math.e * 9 * 4 * 7 / (0.1**8 * 16 * 0.25)
    got = bounds.chi2_rhs(beta, d, gam, **COMMON, constant=5.0)
    assert got == pytest.approx(expected, rel=1e-12)


def test_kl_rhs_hand_value_and_exponents():
    beta, d, gam = 3.0, 2, 7.0
    alpha = 4.0  # admissible: < 1 / (2 * 0.1 * 0.5) = 10
    poly = 0.81 * 2 * math.e * 9 * 4 * 7 / (1e-4 * 0.25 * 4 * 0.25)
    thm = bounds.kl_rhs(beta, d, gam, **COMMON, alpha_kl=alpha)
    assert thm == pytest.approx(math.exp(1.1 / (0.1 * 4.0)) * poly, rel=1e-12)
    proof = bounds.kl_rhs(beta, d, gam, **COMMON, alpha_kl=alpha, kl_exponent="proof")
    assert proof == pytest.approx(math.exp(2 * 1.1 / (0.1 * 4.0)) * poly, rel=1e-12)
    # default alpha_kl = 1 / (2 (1 - gamma) rho): exponent (2 - gamma) 2 rho
    default = bounds.kl_rhs(beta, d, gam, **COMMON)
    assert default == pytest.approx(math.exp(1.1 * 2 * 0.5) * poly, rel=1e-12)
    with pytest.raises(ValueError, match="alpha_kl"):
        bounds.kl_rhs(beta, d, gam, **COMMON, alpha_kl=11.0)


@pytest.mark.parametrize("fn", [bounds.kl_rhs, bounds.chi2_rhs, bounds.tv_rhs])
def test_rhs_bad_input(fn):
    with pytest.raises(ValueError, match="epsilon"):
        fn(1.0, 1, 1.0, **(COMMON | dict(epsilon=11.0)))  # epsilon >= 1 / (1 - gamma)
    with pytest.raises(ValueError, match="discount"):
        fn(1.0, 1, 1.0, **(COMMON | dict(discount=1.0)))
    with pytest.raises(ValueError, match="rho"):
        fn(1.0, 1, 1.0, **(COMMON | dict(rho=-0.1)))
    with pytest.raises(ValueError, match="info_gain"):
        fn(1.0, 1, -1.0, **COMMON)


def test_tv_rho_above_one_raises():
    with pytest.raises(ValueError, match="TV radius"):
        bounds.tv_rhs(1.0, 1, 1.0, **(COMMON | dict(rho=1.5)))


def test_lemma1_hand_value():
    got = bounds.lemma1_model_error_bound(16, 2.0, 3, 4.0)
    assert got == pytest.approx(2 * math.e * 2 * 3 * math.sqrt(4 / 16) + 2 * 3 / 4)
    assert bounds.lemma1_model_error_bound(16, 2.0, 3, 4.0, discretisation_term=False) == pytest.approx(
        2 * math.e * 3
    )


# ---------------------------------------------------------------- fixed point solver
def test_solver_finds_smallest_fixed_point():
    rhs = lambda n: 1000.0 * math.log(n + 1.0) ** 2  # noqa: E731
    n = bounds.solve_sample_complexity(rhs)
    assert n >= rhs(n)
    assert n - 1 < rhs(n - 1)
    assert n == float(int(n))


def test_solver_returns_inf_when_no_fixed_point():
    assert math.isinf(bounds.solve_sample_complexity(lambda n: 2.0 * n, n_max=1e6))


def test_sample_complexity_constant_gamma_matches_direct_solve():
    gam = lambda t: 5.0  # noqa: E731
    kw = dict(info_gain=gam, state_dim=2, input_dim=3, discount=0.9, rho=0.5, epsilon=1.0, delta=0.1,
              B=1.0, sigma=1.0, noise_var=1.0)
    res = bounds.sample_complexity("tv", **kw)
    rhs = lambda n: bounds.tv_rhs(bounds.beta_n(n, 0.1, 1.0, 1.0, 1.0, 3, 2), 2, 5.0,  # noqa: E731
                                  discount=0.9, rho=0.5, epsilon=1.0, sigma=1.0)
    assert res.n >= rhs(res.n) and res.n - 1 < rhs(res.n - 1)
    assert res.info_gain == 5.0
    # monotone: smaller epsilon or smaller TV radius needs more samples
    assert bounds.sample_complexity("tv", **(kw | dict(epsilon=0.5))).n > res.n
    assert bounds.sample_complexity("tv", **(kw | dict(rho=0.1))).n > res.n
    assert bounds.sample_complexity("chi2", **kw).n > 0
    with pytest.raises(ValueError, match="divergence"):
        bounds.sample_complexity("wasserstein", **kw)


# ---------------------------------------------------------------- Gamma_n
def _tiny_problem(seed: int):
    g = torch.Generator().manual_seed(seed)
    kernels = [make_ard_rbf_kernel([0.7, 1.3], 1.0), make_ard_rbf_kernel([2.0, 0.4], 0.5)]
    pool = uniform_pool(4, 2, g)
    return kernels, pool


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("t", [1, 2, 3, 4])
def test_greedy_below_exact_max_and_within_1_minus_1_over_e(seed, t):
    kernels, pool = _tiny_problem(seed)
    lam = 0.1
    greedy = greedy_information_gain(kernels, pool, t, lam).value(t)
    exact = information_gain_brute_force(kernels, pool, t, lam)
    assert greedy <= exact + 1e-10
    assert greedy >= GREEDY_APPROX_FACTOR * exact - 1e-10
    assert exact <= information_gain_upper_bound(kernels, pool, t, lam) + 1e-10
    if t == 1:  # one point: greedy is exact
        assert greedy == pytest.approx(exact, rel=1e-12)


def test_greedy_trace_equals_logdet_of_chosen_multiset():
    g = torch.Generator().manual_seed(3)
    kernels = [make_ard_rbf_kernel([0.5, 0.5, 0.8], 0.3), make_ard_rbf_kernel([1.0, 0.2, 3.0], 2.0)]
    pool = uniform_pool(50, 3, g)
    lam = 1e-2
    trace = greedy_information_gain(kernels, pool, 40, lam)
    for t in (1, 7, 40):
        direct = information_gain_of(kernels, pool[trace.indices[:t]], trace.outputs[:t], lam)
        assert trace.value(t) == pytest.approx(direct, rel=1e-8)
    assert (trace.gains[1:] <= trace.gains[:-1] + 1e-12).all()  # submodular: non-increasing
    assert trace.value(0) == 0.0


def test_greedy_first_pick_is_largest_prior_variance_output():
    kernels, pool = _tiny_problem(0)
    trace = greedy_information_gain(kernels, pool, 1, 0.1)
    assert int(trace.outputs[0]) == 0  # outputscale 1.0 > 0.5
    assert float(trace.gains[0]) == pytest.approx(0.5 * math.log1p(1.0 / 0.1))


def test_estimate_is_monotone_and_labels_its_source():
    s = PAPER_SETTINGS["pendulum"]
    est = InformationGainEstimate(paper_kernels(s), uniform_pool(128, 3, torch.Generator().manual_seed(0)),
                                  1e-4, max_greedy=64)
    ts = [1, 10, 64, 65, 1000, 1e12]
    vals = [est(t) for t in ts]
    assert all(a <= b for a, b in zip(vals, vals[1:]))
    assert est.source(64) == "greedy" and est.source(65) == "spectral_upper"


def test_greedy_deterministic_given_seed():
    s = PAPER_SETTINGS["cartpole"]
    a = InformationGainEstimate(paper_kernels(s), uniform_pool(64, 5, torch.Generator().manual_seed(5)), 1e-4, 32)
    b = InformationGainEstimate(paper_kernels(s), uniform_pool(64, 5, torch.Generator().manual_seed(5)), 1e-4, 32)
    assert torch.equal(a.trace.cumulative, b.trace.cumulative)


def test_information_gain_bad_input():
    kernels, pool = _tiny_problem(0)
    with pytest.raises(ValueError, match="noise_var"):
        greedy_information_gain(kernels, pool, 3, 0.0)
    with pytest.raises(ValueError, match="num_points"):
        greedy_information_gain(kernels, pool, 0, 0.1)
    bad = pool.clone()
    bad[0, 0] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        greedy_information_gain(kernels, bad, 3, 0.1)
    with pytest.raises(ValueError, match="lengthscale"):
        make_ard_rbf_kernel([1.0, -1.0], 1.0)
    with pytest.raises(ValueError, match="max_combinations"):
        information_gain_brute_force(kernels, uniform_pool(30, 2, torch.Generator()), 6, 0.1)


# ---------------------------------------------------------------- CLI
def test_cli_prints_table_for_three_sets(tmp_path):
    out = tmp_path / "table.json"
    cmd = [sys.executable, "-m", "torchrl_dr.theory", "--pool-size", "64", "--max-greedy", "64",
           "--envs", "pendulum", "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                          env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    for word in ("kl", "chi2", "tv", "pendulum"):
        assert word in proc.stdout
    rows = json.loads(out.read_text())
    assert {r["divergence"] for r in rows} == {"kl", "chi2", "tv"}
    assert all(r["n"] > 0 for r in rows)
