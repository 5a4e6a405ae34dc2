"""Tests of the models/ split: linalg (vs linear_operator), the transition layer, the GP variance API."""

import io
import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_dr.models.linalg import cholesky_with_jitter, solve_lower, solve_upper_t
from torchrl_dr.models.transition import DeltaTransitionModel, box_to_unit, unit_to_box


from test_gp import _model  # noqa: E402  (the random GP of test_gp; tests/ is on sys.path under pytest)


def _x(n, di, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, di, generator=g, dtype=torch.float64) * 2 - 1


# ---------------------------------------------------------------------- linalg
def test_old_import_paths_still_work():
    from torchrl_dr.models import gp

    assert gp.solve_lower is solve_lower and gp.solve_upper_t is solve_upper_t
    assert gp.cholesky_with_jitter is cholesky_with_jitter


def test_cholesky_with_jitter_matches_psd_safe_cholesky_when_no_jitter_is_needed():
    psd_safe_cholesky = pytest.importorskip("linear_operator.utils.cholesky").psd_safe_cholesky
    model = _model(ds=3, da=2)
    x = _x(300, 5)
    K = model.kernel(x, x) + torch.diag_embed(model.noise_var[:, None].expand(-1, 300))
    L, jitter = cholesky_with_jitter(K)
    assert torch.equal(jitter, torch.zeros(3, dtype=torch.float64))
    assert torch.equal(L, psd_safe_cholesky(K))  # bit for bit


def test_cholesky_with_jitter_is_relative_per_output_unlike_psd_safe_cholesky():
    psd_safe_cholesky = pytest.importorskip("linear_operator.utils.cholesky").psd_safe_cholesky
    model = _model(noise=0.0)
    x = torch.cat([_x(20, 3), _x(20, 3)[:5]])  # duplicated inputs, no noise: singular
    K = model.kernel(x, x)
    K[1] *= 1e4  # a second output on another scale
    with pytest.warns(RuntimeWarning, match="jitter"):
        L, jitter = cholesky_with_jitter(K)
    mean_diag = K.diagonal(dim1=-2, dim2=-1).mean(-1)
    assert torch.allclose(jitter / mean_diag, torch.full((2,), 1e-10, dtype=torch.float64), rtol=1e-12)
    eye = torch.eye(25, dtype=torch.float64)
    assert torch.allclose(L @ L.mT, K + jitter[:, None, None] * eye, atol=1e-10, rtol=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        L2 = psd_safe_cholesky(K)
    # the library adds one absolute jitter (1e-8 in float64) to every failing member instead
    implied = (L2 @ L2.mT - K).diagonal(dim1=-2, dim2=-1).mean(-1)
    assert not torch.allclose(implied, jitter, rtol=0.5)


def test_triangular_solves_match_torch_and_check_shapes():
    g = torch.Generator().manual_seed(0)
    A = torch.randn(2, 700, 700, generator=g, dtype=torch.float64)
    L = torch.linalg.cholesky(A @ A.mT / 700 + torch.eye(700, dtype=torch.float64))
    B = torch.randn(2, 700, 3, generator=g, dtype=torch.float64)
    ref = torch.linalg.solve_triangular(L, B, upper=False)
    assert torch.allclose(solve_lower(L, B), ref, atol=1e-10)
    assert torch.allclose(solve_upper_t(L, B), torch.linalg.solve_triangular(L.mT, B, upper=True), atol=1e-10)
    with pytest.raises(ValueError, match="square"):
        solve_lower(L[:, :, :5], B)
    with pytest.raises(ValueError, match="match L"):
        solve_upper_t(L, B[:, :5])


# ---------------------------------------------------------------------- transition layer
def test_box_maps_are_inverse():
    low, high = torch.tensor([-2.0, 0.0], dtype=torch.float64), torch.tensor([2.0, 10.0], dtype=torch.float64)
    x = torch.tensor([[-2.0, 0.0], [2.0, 10.0], [0.0, 5.0]], dtype=torch.float64)
    u = box_to_unit(x, low, high)
    assert torch.equal(u, torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0]], dtype=torch.float64))
    assert torch.allclose(unit_to_box(u, low, high), x)


class _ConstantDelta(DeltaTransitionModel):
    """A transition model whose normalised delta is 0.5 everywhere, with variance 0.04."""

    def posterior(self, x, return_var=True):
        mean = torch.full((*x.shape[:-1], self.output_dim), 0.5, dtype=torch.float64)
        return mean, (torch.full_like(mean, 0.04) if return_var else None)


def test_transition_base_is_a_tensordict_world_model():
    m = _ConstantDelta([-3.0, -8.0], [3.0, 8.0], [-2.0], [2.0], angle_dims=(0,))
    td = TensorDict({"observation": torch.tensor([[3.0, 0.0], [0.0, 1.0]]), "action": torch.zeros(2, 1)}, [2])
    m(td)
    nxt, std = td["next", "observation"], td["next", "observation_std"]
    # delta 0.5 x half-width (3, 8); the angle 3 + 1.5 wraps to 4.5 - 2π
    expected = torch.tensor([[4.5 - 2 * torch.pi, 4.0], [1.5, 5.0]])
    assert torch.allclose(nxt, expected, atol=1e-6) and nxt.dtype == torch.float32
    assert torch.allclose(std, torch.tensor([[0.6, 1.6], [0.6, 1.6]]))
    with pytest.raises(KeyError, match="action"):
        m(TensorDict({"observation": torch.zeros(2, 2)}, [2]))
    with pytest.raises(NotImplementedError, match="posterior"):
        DeltaTransitionModel([-1.0], [1.0], [-1.0], [1.0]).predict(torch.zeros(1, 1), torch.zeros(1, 1))


def test_gp_state_dict_keys_and_bytes_are_those_of_the_unsplit_model():
    model = _model()
    model.set_data(_x(7, 3), torch.zeros(7, 2, dtype=torch.float64))
    sd = model.state_dict()
    assert list(sd) == ["state_low", "state_high", "action_low", "action_high", "angle_mask",
                        "lengthscales", "signal_std", "noise_std", "_extra_state"]
    buf = io.BytesIO()
    torch.save(sd, buf)
    buf.seek(0)
    fresh = _model()
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    assert torch.equal(fresh.cholesky, model.cholesky)


# ---------------------------------------------------------------------- variance API
def test_whitened_cross_covariance_gives_the_posterior_variance():
    model = _model(ds=3, da=2)
    model.set_data(_x(40, 5), torch.zeros(40, 3, dtype=torch.float64))
    c = _x(64, 5, seed=2)
    V = model.whitened_cross_covariance(c)
    assert V.shape == (3, 40, 64)
    var = model.prior_variance[:, None] - (V * V).sum(1)
    assert torch.allclose(var.mT, model.posterior_var(c), atol=1e-12)
    sub = model.whitened_cross_covariance(scaled=model.scale_inputs(c), outputs=torch.tensor([2, 0]))
    assert torch.equal(sub, V[[2, 0]])
    empty = _model(ds=3, da=2).whitened_cross_covariance(c)
    assert empty.shape == (3, 0, 64)
    with pytest.raises(ValueError, match="exactly one"):
        model.whitened_cross_covariance()
    with pytest.raises(ValueError, match="outputs"):
        model.whitened_cross_covariance(c, outputs=[3])


def test_incremental_variance_row_and_pivot_match_the_grown_model():
    model = _model(ds=3, da=2)
    model.set_data(_x(30, 5), torch.zeros(30, 3, dtype=torch.float64))
    c = _x(50, 5, seed=2)
    scaled = model.scale_inputs(c)
    V = model.whitened_cross_covariance(scaled=scaled)
    var = model.posterior_var(c).mT  # [do, m]
    j = 17
    # the factor row the candidate j will add is (column j of V, pivot from its variance)
    pivot = model.cholesky_pivot(var[:, j])
    model.add_data(c[j : j + 1], None)
    l, p = model.cholesky_row(30)
    assert torch.allclose(l, V[:, :, j], atol=1e-12) and torch.allclose(p, pivot, atol=1e-12)
    v = model.whitened_row_update(c[j], (l, p), V, scaled)
    assert torch.allclose((var - v * v).mT, model.posterior_var(c), atol=1e-12)
    # float32 V: the product runs in float32, the result is float64
    v32 = model.whitened_row_update(c[j], (l, p), V.float(), scaled)
    assert v32.dtype == torch.float64 and torch.allclose(v32, v, atol=1e-5)
    with pytest.raises(ValueError, match="index"):
        model.cholesky_row(31)
    with pytest.raises(ValueError, match="match V"):
        model.whitened_row_update(c[j], (l[:, :5], p), V, scaled)
