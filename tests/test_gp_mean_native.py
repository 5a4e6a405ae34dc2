"""The fused C kernel of the GP posterior mean (``GPDynamicsModel(mean_kernel="native")``).

Checked against the direct float64 kernel contraction K(x, X) w and the tiled torch path: every
kernel group layout (shared and single outputs), training sets that are not a multiple of the
kernel's block of 8, batches that are not a multiple of its row block, both CPU paths (AVX2 and the
portable scalar loop), thread counts, underflow, non-finite inputs, save / load, the learned env
and a missing or broken compiler.
"""

import shutil

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.models import gp_mean_native
from torchrl_dr.models.gp_mean_native import load_native_mean, native_mean_cache, native_posterior_mean

from test_gp import sim_gp  # noqa: E402  (tests/ is on sys.path under pytest)

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc) on PATH")


def _gp(ds=3, da=2, n=45, shared=True, seed=0, ls_scale=1.0):
    g = torch.Generator().manual_seed(seed)
    ls = ls_scale * (0.3 + 2 * torch.rand(ds, ds + da, generator=g, dtype=torch.float64))
    alpha = 0.2 + torch.rand(ds, generator=g, dtype=torch.float64)
    if shared:  # outputs 0 and 2 share one kernel group (as Reacher's two target outputs do)
        ls[2], alpha[2] = ls[0], alpha[0]
    model = GPDynamicsModel(-2 * torch.ones(ds), 2 * torch.ones(ds), -torch.ones(da), torch.ones(da),
                            lengthscales=ls, signal_std=alpha, noise_std=0.01)
    x = torch.rand(n, ds + da, generator=g, dtype=torch.float64) * 2 - 1
    y = torch.sin(3 * x[:, :ds]) + 0.05 * torch.randn(n, ds, generator=g, dtype=torch.float64)
    model.add_data(x, y)
    return model


def _queries(b, di, seed=5, scale=1.2):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, di, generator=g, dtype=torch.float64) * 2 - 1) * scale


def _direct(model, x):
    return model.posterior(x, return_var=True)[0]  # the direct kernel path (the variance forces it)


def _rounding_bar(model, x):
    """1e-13 of sum_i |w_li k_l(x, x_i)| [b, do]: float64 rounding of the sum, whichever order it takes."""
    w, _, _ = model._mean_weights()
    k = model.kernel(x, model.train_inputs)  # [do, b, n]
    return 1e-13 * (k * w.abs()[:, None, :]).sum(-1).mT


@pytest.mark.parametrize("n,b,shared", [(45, 13, True), (64, 4, False), (8, 1, True), (203, 37, False)])
def test_native_mean_matches_the_direct_kernel_and_the_tiled_path(n, b, shared):
    model = _gp(n=n, shared=shared)
    x = _queries(b, model.input_dim)
    ref, tiled = _direct(model, x), model.posterior(x, return_var=False)[0]
    model.mean_kernel = "native"
    nat = model.posterior(x, return_var=False)[0]
    bar = _rounding_bar(model, x)
    assert nat.shape == ref.shape == (b, model.output_dim) and nat.dtype == torch.float64
    assert ((nat - ref).abs() <= bar).all()
    assert ((nat - tiled).abs() <= 2 * bar).all()
    assert not torch.equal(nat, torch.zeros_like(nat))


def test_native_mean_on_reacher_matches_the_direct_kernel():
    """Reacher's GP: 7 kernel groups for 8 outputs (the two target outputs share one), huge length-scales."""
    _, model = sim_gp("reacher", 300, torch.Generator().manual_seed(0))
    x = _queries(77, model.input_dim)
    ref = _direct(model, x)
    model.mean_kernel = "native"
    assert [2, 3] in model._mean_tiles()[1]
    mean, var = model.posterior(x.reshape(7, 11, -1), return_var=False)
    assert var is None and mean.shape == (7, 11, model.output_dim)
    assert ((mean.reshape(77, -1) - ref).abs() <= _rounding_bar(model, x)).all()
    assert ((mean.reshape(77, -1) - ref).abs().max(0).values / model.train_targets.std(0)).max() < 1e-9


def test_the_scalar_loop_and_every_thread_count_agree_with_the_vectorised_path():
    model = _gp(n=203)
    x = _queries(37, model.input_dim)
    w, _, _ = model._mean_weights()
    cache = native_mean_cache(model.train_inputs, model.lengthscales, model.signal_std, w, model._mean_tiles()[1])
    one = native_posterior_mean(cache, x, num_threads=1)
    two = native_posterior_mean(cache, x, num_threads=2)
    scalar = native_posterior_mean(cache, x, num_threads=1, vectorize=False)
    assert torch.equal(one, two)  # every row is computed by one thread alone
    bar = _rounding_bar(model, x)
    assert ((scalar - one).abs() <= bar).all() and not torch.equal(scalar, one)  # two evaluations of 2^y
    assert ((scalar - _direct(model, x)).abs() <= bar).all()


def test_kernel_terms_below_float64_range_are_zero_not_garbage():
    # tiny length-scales: queries far from every training point in kernel units (k ~ e^-10^5)
    model = _gp(n=24, ls_scale=1e-3)
    x = _queries(9, model.input_dim, seed=11) + 3.0
    model.mean_kernel = "native"
    nat = model.posterior(x, return_var=False)[0]
    assert torch.equal(nat, torch.zeros_like(nat))
    assert torch.equal(_direct(model, x), torch.zeros_like(nat))


def test_non_finite_inputs_propagate_as_on_the_direct_path():
    model = _gp()
    model.mean_kernel = "native"
    x = _queries(6, model.input_dim)
    x[2, 1] = float("nan")
    mean = model.posterior(x, return_var=False)[0]
    assert torch.isnan(mean[2]).all() and torch.isfinite(mean[[0, 1, 3, 4, 5]]).all()


def test_mean_kernel_is_validated_saved_when_native_and_restored():
    with pytest.raises(ValueError, match=r"mean_kernel must be one of \['tiled', 'native'\], got 'fused'"):
        _gp().mean_kernel = "fused"
    model = _gp()
    assert "mean_kernel" not in model.state_dict()["_extra_state"]  # the default: saved files unchanged
    model.mean_kernel = "native"
    sd = model.state_dict()
    assert sd["_extra_state"]["mean_kernel"] == "native"
    other = _gp(seed=3)
    other.load_state_dict(sd)
    x = _queries(5, model.input_dim)
    assert other.mean_kernel == "native"
    assert torch.equal(other.posterior(x, return_var=False)[0], model.posterior(x, return_var=False)[0])


def test_the_cache_follows_new_data():
    model = _gp(n=40)
    model.mean_kernel = "native"
    x = _queries(7, model.input_dim)
    before = model.posterior(x, return_var=False)[0]
    g = torch.Generator().manual_seed(9)
    model.add_data(torch.rand(5, model.input_dim, generator=g, dtype=torch.float64),
                   torch.rand(5, model.output_dim, generator=g, dtype=torch.float64))
    after = model.posterior(x, return_var=False)[0]
    assert not torch.equal(before, after)
    assert ((after - _direct(model, x)).abs() <= _rounding_bar(model, x)).all()


def test_the_learned_env_on_the_native_mean_steps_as_on_the_tiled_one():
    from torchrl_dr.envs import GPModelEnv

    (sim, tiled), (_, native) = (sim_gp("pendulum", 60, torch.Generator().manual_seed(0), mean_kernel=k)
                                 for k in ("tiled", "native"))
    models = [tiled, native]
    g = torch.Generator().manual_seed(1)
    alo, ahi = sim.action_bounds
    check_env_specs(GPModelEnv(models[1], sim, seed=0, mode="mean"))
    envs = [GPModelEnv(m, sim, seed=0, mode="mean") for m in models]
    act = alo + (ahi - alo) * torch.rand(5, 3, sim.action_dim, generator=g)
    tds = [e.reset(TensorDict({}, [3])) for e in envs]
    for t in range(5):
        for i, e in enumerate(envs):
            tds[i].set("action", act[t])
            tds[i] = e.step(tds[i])["next"].exclude("reward", "done", "terminated", "truncated")
        assert torch.allclose(tds[0]["observation"], tds[1]["observation"], rtol=0, atol=1e-6)  # float32 states


def test_a_missing_or_failing_compiler_is_named(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCHRL_DR_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-cc-xyz")
    with pytest.raises(RuntimeError, match=r"needs a C compiler: CC='no-such-cc-xyz' is not on PATH"):
        load_native_mean()
    monkeypatch.setenv("CC", "false")  # runs, and fails
    with pytest.raises(RuntimeError, match=r"compiling gp_mean_native.c failed"):
        load_native_mean()
    assert not list(tmp_path.glob("*.so"))  # nothing half-written is left to load
    assert not gp_mean_native.native_mean_available()


def test_a_compiler_without_openmp_builds_a_serial_kernel(monkeypatch, tmp_path):
    cc = tmp_path / "cc-no-openmp"
    cc.write_text('#!/bin/sh\nfor a in "$@"; do [ "$a" = "-fopenmp" ] && { echo "unsupported option -fopenmp" >&2; '
                  'exit 1; }; done\nexec cc "$@"\n')
    cc.chmod(0o755)
    monkeypatch.setenv("TORCHRL_DR_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(cc))
    lib = load_native_mean()
    assert lib.gp_mean_openmp() == 0
    model = _gp(n=64)
    x = _queries(9, model.input_dim)
    ref = _direct(model, x)
    model.mean_kernel = "native"
    assert ((model.posterior(x, return_var=False)[0] - ref).abs() <= _rounding_bar(model, x)).all()
    monkeypatch.delenv("CC")
    assert load_native_mean().gp_mean_openmp() == 1  # the default compiler's build has it


def test_bad_query_shapes_are_refused():
    model = _gp()
    w, _, _ = model._mean_weights()
    cache = native_mean_cache(model.train_inputs, model.lengthscales, model.signal_std, w, model._mean_tiles()[1])
    with pytest.raises(ValueError, match=r"x must be \[b, 5\], got shape \(4, 3\)"):
        native_posterior_mean(cache, torch.zeros(4, 3, dtype=torch.float64))


def test_the_config_refuses_native_off_the_cpu_or_without_a_compiler(monkeypatch, tmp_path):
    from omegaconf import OmegaConf

    from torchrl_dr.pipeline.config.model import validate_model_choices

    cfg = OmegaConf.create({"model": {"hyperparameters": "paper", "mean_kernel": "native"}, "device": "cuda"})
    with pytest.raises(ValueError, match=r"model.mean_kernel='native' runs on the CPU only, got device='cuda'"):
        validate_model_choices(cfg)
    cfg.device = "cpu"
    validate_model_choices(cfg)  # builds the kernel here, before any stage
    monkeypatch.setenv("TORCHRL_DR_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-cc-xyz")
    with pytest.raises(ValueError, match=r"model.mean_kernel='native' cannot be built here: .*'no-such-cc-xyz'"):
        validate_model_choices(cfg)


def test_the_mvr_key_leaves_the_tiled_default_out():
    from torchrl_dr.pipeline import keys

    env, coll = {"name": "pendulum"}, {"budget": 10}
    tiled = keys.mvr_stage_key(env, 0, {"hyperparameters": "paper", "mean_kernel": "tiled"}, coll, {})
    assert tiled == keys.mvr_stage_key(env, 0, {"hyperparameters": "paper"}, coll, {})  # keys made before it
    native = keys.mvr_stage_key(env, 0, {"hyperparameters": "paper", "mean_kernel": "native"}, coll, {})
    assert native["model"]["mean_kernel"] == "native" and native != tiled
