"""Property-based tests (hypothesis) of the robust duals and of the simulator contract.

Duals (``worst_case_expectation``), for random atoms V, nominal weights p_hat and radii rho:
monotone non-increasing in rho, between min V and E_p_hat[V], equivariant under V -> a V + b
(a > 0) and under a joint permutation of (V, p_hat), and equal to a brute-force primal solve
(scipy ``linprog`` for TV, SLSQP for KL and chi2, the solvers of test_duals.py) on small K.

Simulators (docs/CONTRACTS.md): for random batch shapes, dtypes, states and actions, ``query``
returns the state's shape and dtype, finite values, and counts exactly one query per transition;
a NaN/inf anywhere in the state or action raises ``ValueError`` naming the argument and counts
nothing; knob overrides are accepted exactly inside each constant's physical range.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from test_duals import PRIMAL  # the scipy primal solvers (tests/ is on sys.path under pytest)
from torchrl_dr.envs import make_simulator
from torchrl_dr.objectives import worst_case_expectation

# derandomized: CI runs the same examples every time
FAST = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
DIVERGENCE = st.sampled_from(["tv", "kl", "chi2"])
TOL = 1e-6


def _rho(divergence: str):
    high = 1.0 if divergence == "tv" else 5.0
    return st.floats(min_value=1e-3, max_value=high, allow_nan=False)


@st.composite
def problems(draw, max_k: int = 8):
    """(divergence, V [K] float64, p_hat [K] or None, rho)."""
    divergence = draw(DIVERGENCE)
    k = draw(st.integers(min_value=1, max_value=max_k))
    v = draw(st.lists(st.floats(min_value=-10.0, max_value=10.0, allow_nan=False), min_size=k, max_size=k))
    w = None
    if draw(st.booleans()):
        raw = draw(st.lists(st.floats(min_value=0.05, max_value=1.0), min_size=k, max_size=k))
        w = torch.tensor(raw, dtype=torch.float64)
        w = w / w.sum()
    return divergence, torch.tensor(v, dtype=torch.float64), w, draw(_rho(divergence))


def _mean(v: torch.Tensor, w: torch.Tensor | None) -> float:
    return float(v.mean()) if w is None else float(v @ w)


def _scale(v: torch.Tensor) -> float:
    return 1.0 + float(v.abs().max())


# ----------------------------------------------------------------------------- duals
@FAST
@given(problems(), st.floats(min_value=1e-3, max_value=1.0))
def test_dual_is_monotone_non_increasing_in_rho(problem, fraction):
    divergence, v, w, rho = problem
    smaller = rho * fraction
    big = worst_case_expectation(v, rho, divergence, w).item()
    small = worst_case_expectation(v, smaller, divergence, w).item()
    assert big <= small + TOL * _scale(v)


@FAST
@given(problems())
def test_dual_lies_between_the_minimum_and_the_nominal_mean(problem):
    divergence, v, w, rho = problem
    out = worst_case_expectation(v, rho, divergence, w).item()
    support_min = float(v.min()) if w is None else float(v[w > 0].min())
    assert support_min - TOL * _scale(v) <= out <= _mean(v, w) + TOL * _scale(v)


@FAST
@given(problems(), st.floats(min_value=1e-2, max_value=100.0), st.floats(min_value=-50.0, max_value=50.0))
def test_dual_is_affine_equivariant(problem, a, b):
    divergence, v, w, rho = problem
    base = worst_case_expectation(v, rho, divergence, w).item()
    moved = worst_case_expectation(a * v + b, rho, divergence, w).item()
    assert moved == pytest.approx(a * base + b, abs=1e-6 * (abs(a) * _scale(v) + abs(b) + 1.0))


@FAST
@given(problems(), st.randoms(use_true_random=False))
def test_dual_is_invariant_to_a_joint_permutation_of_atoms_and_weights(problem, rnd):
    divergence, v, w, rho = problem
    perm = list(range(v.numel()))
    rnd.shuffle(perm)
    perm = torch.tensor(perm)
    base = worst_case_expectation(v, rho, divergence, w).item()
    permuted = worst_case_expectation(v[perm], rho, divergence, None if w is None else w[perm]).item()
    assert permuted == pytest.approx(base, abs=1e-9 * _scale(v))


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(problems(max_k=6))
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_dual_equals_a_brute_force_primal_solve(problem):
    divergence, v, w, rho = problem
    assume(v.numel() >= 2)
    # the primal solvers work on atoms in [0, 1] (RFQI's rescaled values); use the affine map
    lo, hi = float(v.min()), float(v.max())
    assume(hi - lo > 1e-6)
    u = (v - lo) / (hi - lo)
    w_np = np.full(v.numel(), 1.0 / v.numel()) if w is None else w.numpy()
    ours = worst_case_expectation(u, rho, divergence, w).item()
    ref = PRIMAL[divergence](u.numpy(), w_np, rho)
    assert ours == pytest.approx(ref, abs=1e-5), (divergence, u.tolist(), w_np.tolist(), rho)


# ----------------------------------------------------------------------------- simulators
SIMULATORS = {name: make_simulator(name) for name in ("pendulum", "cartpole", "reacher")}
NAMES = st.sampled_from(sorted(SIMULATORS))
SHAPES = st.lists(st.integers(min_value=1, max_value=3), max_size=2).map(tuple)
DTYPES = st.sampled_from([torch.float32, torch.float64])


@st.composite
def batches(draw):
    """(simulator, state [..., ds], action [..., da]): states in the state box, actions up to 2x the action box."""
    sim = SIMULATORS[draw(NAMES)].with_params()
    shape, dtype = draw(SHAPES), draw(DTYPES)
    gen = torch.Generator().manual_seed(draw(st.integers(min_value=0, max_value=2**31 - 1)))
    s_lo, s_hi = sim.state_bounds
    a_lo, a_hi = sim.action_bounds
    s = (s_lo + (s_hi - s_lo) * torch.rand(*shape, sim.state_dim, generator=gen)).to(dtype)
    a = (2 * a_lo + 2 * (a_hi - a_lo) * torch.rand(*shape, sim.action_dim, generator=gen)).to(dtype)
    return sim, s, a


@FAST
@given(batches())
def test_query_keeps_shape_and_dtype_and_counts_each_transition(batch):
    sim, s, a = batch
    out = sim.query(s, a)
    assert out.shape == s.shape and out.dtype == s.dtype
    assert torch.isfinite(out).all()
    assert sim.num_queries == math.prod(s.shape[:-1])
    r = sim.reward(s, a, out)
    assert r.shape == s.shape[:-1] and torch.isfinite(r).all()
    r_min, r_max = sim.reward_bounds
    # rewards of states in the state box lie in reward_bounds (the duals' [0, 1] rescaling needs it)
    inside = ((out >= sim.state_bounds[0].to(out.dtype)) & (out <= sim.state_bounds[1].to(out.dtype))).all(-1)
    assert ((r[inside] >= r_min - 1e-4) & (r[inside] <= r_max + 1e-4)).all()


@FAST
@given(batches(), st.sampled_from(["state", "action"]), st.sampled_from([math.nan, math.inf, -math.inf]),
       st.integers(min_value=0, max_value=10**6))
def test_query_rejects_nan_and_inf_anywhere(batch, which, bad, where):
    sim, s, a = batch
    target = (s if which == "state" else a).clone()
    flat = target.reshape(-1)
    flat[where % flat.numel()] = bad
    with pytest.raises(ValueError, match=rf"{which} contains NaN or inf"):
        sim.query(target, a) if which == "state" else sim.query(s, target)
    assert sim.num_queries == 0


@FAST
@given(NAMES, st.data())
def test_knob_overrides_are_accepted_exactly_inside_the_physical_range(name, data):
    sim = SIMULATORS[name]
    knob = data.draw(st.sampled_from(sorted(sim.params)), label="knob")
    value = data.draw(st.one_of(st.floats(min_value=-5.0, max_value=5.0), st.sampled_from([0.0, math.nan, math.inf])),
                      label="value")
    valid = math.isfinite(value)
    if knob in type(sim).positive_params:
        valid = valid and value > 0
    if knob in type(sim).nonnegative_params:
        valid = valid and value >= 0
    if valid:
        changed = sim.with_params(**{knob: value})
        assert changed.params[knob] == value
        assert {k: v for k, v in changed.params.items() if k != knob} == {
            k: v for k, v in sim.params.items() if k != knob}
        assert changed.num_queries == 0
    else:
        with pytest.raises(ValueError, match=knob):
            sim.with_params(**{knob: value})
