"""Tests of GPDynamicsModel: gpytorch oracle, incremental == refit, round trips, input checks."""

import io
import math
import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_dr.angles import wrap_angle
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.models.gp_fit import make_gpytorch_model


def _model(ds=2, da=1, seed=0, noise=0.01):
    g = torch.Generator().manual_seed(seed)
    ls = 0.3 + 2 * torch.rand(ds, ds + da, generator=g, dtype=torch.float64)
    alpha = 0.2 + torch.rand(ds, generator=g, dtype=torch.float64)
    return GPDynamicsModel(
        -torch.ones(ds) * 2, torch.ones(ds) * 2, -torch.ones(da), torch.ones(da),
        lengthscales=ls, signal_std=alpha, noise_std=noise,
    )


def sim_gp(system, n, g, **kwargs):
    """(simulator, GP with the system's hyperparameters on n uniform random transitions of its boxes)."""
    from torchrl_dr.envs import make_simulator

    sim = make_simulator(system)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    s = lo + (hi - lo) * torch.rand(n, sim.state_dim, generator=g)
    a = alo + (ahi - alo) * torch.rand(n, sim.action_dim, generator=g)
    model = GPDynamicsModel.from_simulator(sim, hyperparams=system, **kwargs)
    model.add_transitions(s, a, sim.query(s, a))
    return sim, model


def _data(n, di, do, seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, di, generator=g, dtype=torch.float64) * 2 - 1
    y = torch.sin(3 * x[:, :1]) * torch.arange(1, do + 1) / do + 0.05 * torch.randn(n, do, generator=g, dtype=torch.float64)
    return x, y


def test_posterior_matches_gpytorch_exactgp():
    gpytorch = pytest.importorskip("gpytorch")
    model = _model(ds=3, da=2)
    x, y = _data(60, 5, 3)
    model.set_data(x, y)
    xs = torch.rand(30, 5, dtype=torch.float64) * 2 - 1
    mean, var = model.posterior(xs)
    gp, lik = make_gpytorch_model(x, y, model.lengthscales, model.signal_std, model.noise_std)
    gp.eval()
    lik.eval()
    with torch.no_grad(), gpytorch.settings.fast_pred_var(False), gpytorch.settings.max_cholesky_size(10**6), \
            gpytorch.settings.fast_computations(False, False, False):
        post = gp(xs.unsqueeze(0).expand(3, -1, -1))
        ref_mean, ref_var = post.mean.mT, post.variance.mT
    assert torch.allclose(mean, ref_mean, atol=1e-6, rtol=0)
    assert torch.allclose(var, ref_var, atol=1e-6, rtol=0)
    # and the variance is not trivially the prior
    assert (var < model.signal_std**2 * 0.5).any()


def test_incremental_updates_equal_full_refit():
    x, y = _data(37, 3, 2, seed=3)
    inc = _model()
    for lo, hi in [(0, 1), (1, 2), (2, 9), (9, 10), (10, 30), (30, 37)]:
        inc.add_data(x[lo:hi], y[lo:hi])
    full = _model()
    full.set_data(x, y)
    assert torch.allclose(inc.cholesky, full.cholesky, atol=1e-10)
    xs = torch.rand(50, 3, dtype=torch.float64) * 2 - 1
    m1, v1 = inc.posterior(xs)
    m2, v2 = full.posterior(xs)
    assert torch.allclose(m1, m2, atol=1e-9) and torch.allclose(v1, v2, atol=1e-10)


def test_pending_inputs_give_variance_and_block_mean():
    x, y = _data(12, 3, 2)
    pend = _model()
    pend.add_data(x[:5], y[:5])
    pend.add_data(x[5:], None)
    assert pend.num_pending == 7
    with pytest.raises(RuntimeError, match="pending"):
        pend.posterior(x[:2])
    full = _model()
    full.set_data(x, y)
    xs = torch.rand(9, 3, dtype=torch.float64) * 2 - 1
    _, var_f = full.posterior(xs)
    assert torch.allclose(pend.posterior_var(xs), var_f, atol=1e-10)
    pend.set_pending_targets(y[5:])
    assert torch.allclose(pend.posterior(xs)[0], full.posterior(xs)[0], atol=1e-9)
    with pytest.raises(ValueError, match="pending"):
        pend.set_pending_targets(y[:1])


def test_state_dict_round_trip_identical_predictions():
    model = _model()
    x, y = _data(25, 3, 2)
    model.add_data(x[:20], y[:20])
    model.add_data(x[20:], y[20:])
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    fresh = GPDynamicsModel(-torch.ones(2) * 2, torch.ones(2) * 2, -torch.ones(1), torch.ones(1))
    fresh.load_state_dict(torch.load(buf))
    xs = torch.rand(40, 3, dtype=torch.float64) * 2 - 1
    m1, v1 = model.posterior(xs)
    m2, v2 = fresh.posterior(xs)
    assert torch.equal(m1, m2) and torch.equal(v1, v2)
    assert torch.equal(fresh.lengthscales, model.lengthscales)
    # the loaded model keeps learning incrementally
    fresh.add_data(x[:1] * 0.5, y[:1])
    assert fresh.num_train == 26


def test_near_singular_gets_jitter_with_warning_and_impossible_raises():
    model = _model(noise=0.0)
    x = torch.zeros(6, 3, dtype=torch.float64)  # six identical inputs, no noise: singular
    y = torch.zeros(6, 2, dtype=torch.float64)
    with pytest.warns(RuntimeWarning, match="jitter"):
        model.set_data(x, y)
    mean, var = model.posterior(torch.zeros(1, 3, dtype=torch.float64))
    assert torch.isfinite(mean).all() and torch.isfinite(var).all()
    inc = _model(noise=0.0)
    inc.add_data(x[:1], y[:1])  # one point: fine
    with pytest.warns(RuntimeWarning, match="jitter"):
        inc.add_data(x[1:2], y[1:2])  # the same point again: zero Schur complement
    assert torch.isfinite(inc.posterior(x[:1])[1]).all()
    strict = GPDynamicsModel([-1, -1], [1, 1], [-1], [1], noise_std=0.0, max_rel_jitter=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(ValueError, match="not positive definite"):
            strict.set_data(x, y)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_data_raises(bad):
    model = _model()
    x, y = _data(5, 3, 2)
    y[2, 1] = bad
    with pytest.raises(ValueError, match="non-finite"):
        model.add_data(x, y)
    x2 = x.clone()
    x2[0, 0] = bad
    with pytest.raises(ValueError, match="non-finite"):
        model.set_data(x2, torch.zeros(5, 2))
    s = torch.zeros(3, 2)
    s_next = s.clone()
    s_next[0, 0] = bad
    with pytest.raises(ValueError, match="non-finite"):
        model.add_transitions(s, torch.zeros(3, 1), s_next)
    assert model.num_train == 0


def test_bad_shapes_and_bounds_raise():
    model = _model()
    with pytest.raises(ValueError, match="trailing dim 2"):
        model.predict(torch.zeros(4, 3), torch.zeros(4, 1))
    with pytest.raises(ValueError, match="lengthscales"):
        model.set_hyperparameters(torch.ones(5, 5), 1.0, 0.01)
    with pytest.raises(ValueError, match="signal_std"):
        model.set_hyperparameters(torch.ones(2, 3), -1.0, 0.01)
    with pytest.raises(ValueError, match="state_high"):
        GPDynamicsModel([0, 0], [1, -1], [0], [1])
    with pytest.raises(ValueError, match="angle_dims"):
        GPDynamicsModel([0, 0], [1, 1], [0], [1], angle_dims=(2,))


def test_normalisation_unwraps_and_wraps_angles():
    model = GPDynamicsModel([-math.pi, -8], [math.pi, 8], [-2], [2], angle_dims=(0,))
    s = torch.tensor([[3.1, 0.0]], dtype=torch.float64)
    s_next = torch.tensor([[-3.1, 1.0]], dtype=torch.float64)
    y = model.normalize_delta(s, s_next)
    expected_dtheta = 2 * math.pi - 6.2
    assert torch.allclose(y, torch.tensor([[2 * expected_dtheta / (2 * math.pi), 2 * 1.0 / 16]], dtype=torch.float64))
    back = model.denormalize_delta(s, y)
    assert torch.allclose(back, s_next, atol=1e-12)
    x = model.normalize_input(torch.tensor([[math.pi, -8.0]]), torch.tensor([[0.0]]))
    assert torch.allclose(x, torch.tensor([[1.0, -1.0, 0.0]], dtype=torch.float64))
    st, ac = model.denormalize_input(x)
    assert torch.allclose(st, torch.tensor([[math.pi, -8.0]], dtype=torch.float64))
    assert torch.allclose(wrap_angle(torch.tensor([3 * math.pi / 2])), torch.tensor([-math.pi / 2]))


def test_tensordict_forward_learns_a_function_and_batches():
    g = torch.Generator().manual_seed(0)
    model = GPDynamicsModel([-math.pi, -8], [math.pi, 8], [-2], [2], angle_dims=(0,),
                            lengthscales=[[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]], signal_std=[0.5, 0.5])

    def f(s, a):
        th, om = s[..., 0], s[..., 1]
        om2 = om + (15 * torch.sin(th) + 3 * a[..., 0]) * 0.05
        return torch.stack([wrap_angle(th + om2 * 0.05), om2], -1)

    s = torch.stack([torch.rand(300, generator=g) * 2 * math.pi - math.pi, torch.rand(300, generator=g) * 16 - 8], -1)
    a = torch.rand(300, 1, generator=g) * 4 - 2
    model.fit(TensorDict({"observation": s, "action": a, ("next", "observation"): f(s, a)}, [300]))
    st = torch.stack([torch.rand(4, 5, generator=g) * 4 - 2, torch.rand(4, 5, generator=g) * 8 - 4], -1)
    at = torch.rand(4, 5, 1, generator=g) * 2 - 1
    td = model(TensorDict({"observation": st, "action": at}, [4, 5]))
    pred = td["next", "observation"]
    assert pred.shape == (4, 5, 2) and pred.dtype == torch.float32
    assert td["next", "observation_std"].shape == (4, 5, 2)
    err = wrap_angle(pred - f(st, at))
    assert err.abs().max() < 0.05
    # an untrained model predicts s' = s (prior mean of the delta is 0)
    empty = GPDynamicsModel([-1, -1], [1, 1], [-1], [1])
    nxt, std = empty.predict(st * 0.1, at)
    assert torch.allclose(nxt, st * 0.1) and torch.allclose(std, torch.ones_like(std))


def test_fit_hyperparameters_increases_marginal_likelihood():
    pytest.importorskip("gpytorch")
    x, y = _data(80, 3, 2, seed=5)
    model = GPDynamicsModel([-1, -1], [1, 1], [-1], [1], lengthscales=5.0, signal_std=0.1)
    model.set_data(x, y)
    first = model.fit_hyperparameters(iterations=1)
    out = model.fit_hyperparameters(iterations=60, lr=0.1)
    assert out["mll"] > first["mll"] + 1.0
    assert torch.allclose(out["noise_std"], torch.full((2,), 0.01, dtype=torch.float64))
    assert torch.equal(model.lengthscales, out["lengthscales"])
    # the relevant input (x0 drives y) gets the shortest lengthscale
    assert (model.lengthscales.argmin(-1) == 0).all()


def test_corrupt_state_dict_raises():
    model = _model()
    x, y = _data(12, 3, 2)
    model.add_data(x, y)
    good = model.state_dict()

    def fresh():
        return GPDynamicsModel(-torch.ones(2) * 2, torch.ones(2) * 2, -torch.ones(1), torch.ones(1))

    extra = next(k for k in good if k.endswith("_extra_state"))
    bad = dict(good)
    bad[extra] = {**good[extra], "L": good[extra]["L"][:, :5, :5]}
    with pytest.raises(ValueError, match=r"L has shape \(2, 5, 5\), expected \(2, 12, 12\)"):
        fresh().load_state_dict(bad)
    x_nan = good[extra]["x"].clone()
    x_nan[3, 1] = float("nan")
    bad[extra] = {**good[extra], "x": x_nan}
    with pytest.raises(ValueError, match="GP state x contains 1 non-finite"):
        fresh().load_state_dict(bad)
    bad[extra] = {k: v for k, v in good[extra].items() if k != "y"}
    with pytest.raises(ValueError, match="entries"):
        fresh().load_state_dict(bad)
    bad = {**good, "lengthscales": -good["lengthscales"]}
    with pytest.raises(ValueError, match="lengthscales must be finite and > 0"):
        fresh().load_state_dict(bad)
    bad = {**good, extra: {**good[extra], "n_pending": torch.tensor(13)}}
    with pytest.raises(ValueError, match="n_pending"):
        fresh().load_state_dict(bad)
    bad = {**good, "noise_std": torch.full_like(good["noise_std"], float("nan"))}
    with pytest.raises(ValueError, match="noise_std must be finite and >= 0"):
        fresh().load_state_dict(bad)
    # noise-free models (noise_std = 0, allowed by set_hyperparameters) still round-trip
    exact = _model()
    exact.set_hyperparameters(exact.lengthscales, exact.signal_std, 0.0)
    exact.add_data(x[:3], y[:3])
    loaded = fresh()
    loaded.load_state_dict(exact.state_dict())
    assert torch.equal(loaded.noise_std, torch.zeros_like(loaded.noise_std))


def test_tiled_mean_path_equals_direct_kernel_mean_on_reacher():
    """The mean-only path (tiles of addmm + exp + mv) gives the float64 numbers of K(x, X) w."""
    g = torch.Generator().manual_seed(0)
    _, model = sim_gp("reacher", 300, g)
    xq = torch.rand(77, model.input_dim, generator=g, dtype=torch.float64) * 2.4 - 1.2
    w = model._mean_weights()[0]
    direct = (model.kernel(xq, model.train_inputs).double() @ w[:, :, None])[..., 0].mT  # [77, do]
    scale = model.train_targets.std(0)
    assert [2, 3] in model._mean_tiles()[1]  # the two target outputs share ℓ and α: one exp tile
    for tile in (16, 25, 512):
        tiled = model._posterior_mean_tiled(model.scale_inputs(xq), tile=tile)
        assert ((tiled - direct).abs() / scale).max() < 1e-9, tile
    mean, var = model.posterior(xq.reshape(7, 11, -1), return_var=False)
    assert var is None and mean.shape == (7, 11, model.output_dim)
    assert torch.allclose(mean.reshape(77, -1), direct, rtol=0, atol=1e-9 * float(scale.max()))
    # with the variance requested the mean comes from the direct kernel path: same numbers
    assert torch.allclose(model.posterior(xq)[0], direct, rtol=0, atol=1e-9 * float(scale.max()))


def test_mean_path_far_inputs_fall_back_without_overflow():
    """Query points with ½‖x/ℓ‖² beyond the exponent headroom use the capped direct kernel."""
    model = _model(ds=2, da=1)
    x, y = _data(40, 3, 2)
    model.set_data(x, y)
    far = torch.full((3, 3), 60.0, dtype=torch.float64)  # ‖x/ℓ‖² >> 1400
    mean, _ = model.posterior(far, return_var=False)
    assert torch.isfinite(mean).all()
    assert torch.allclose(mean, torch.zeros_like(mean), atol=1e-12)  # k underflows: the prior mean
