"""FQILoss / RFQILoss: contract, gradients, state dict, errors, and a known robust optimum."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate

from torchrl_dr.modules import ActionVAE, PerturbationActor, TwinCritic
from torchrl_dr.objectives import FQILoss, RFQILoss, worst_case_expectation

# Losses built without a SoftUpdate (contract tests) make TorchRL warn about it; that is intended.
pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

R_BOUNDS = (-16.3, 0.0)
A_BOUNDS = ([-2.0], [2.0])


def _batch(b: int, k: int | None = None, seed: int = 0, terminated: bool = False) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    data = {
        "observation": torch.randn(b, 3, generator=g),
        "action": torch.rand(b, 1, generator=g) * 4 - 2,
        ("next", "observation"): torch.randn(b, 3, generator=g),
        ("next", "reward"): -torch.rand(b, 1, generator=g) * 16,
        ("next", "done"): torch.full((b, 1), terminated),
        ("next", "terminated"): torch.full((b, 1), terminated),
        ("next", "truncated"): torch.zeros(b, 1, dtype=torch.bool),
    }
    if k is not None:
        data[("next", "observation_samples")] = torch.randn(b, k, 3, generator=g)
        data[("next", "reward_samples")] = -torch.rand(b, k, 1, generator=g) * 16
    return TensorDict(data, [b])


def _small_nets(obs_dim: int = 3, act_dim: int = 1) -> dict:
    return {
        "vae_network": ActionVAE(obs_dim, act_dim, hidden=(32, 32)),
        "actor_network": PerturbationActor(obs_dim, act_dim, hidden=(32, 32)),
        "qvalue_network": TwinCritic(obs_dim, act_dim, hidden=(32, 32)),
    }


CONFIGS = {
    "fqi_single": (lambda **kw: FQILoss(3, 1, **kw), None),
    "fqi_k": (lambda **kw: FQILoss(3, 1, sample_mode="k_samples", **kw), 5),
    "rfqi_tv_single": (lambda **kw: RFQILoss(3, 1, divergence="tv", rho=0.3, sample_mode="single", **kw), None),
    "rfqi_tv_k": (lambda **kw: RFQILoss(3, 1, divergence="tv", rho=0.3, **kw), 5),
    "rfqi_kl_k": (lambda **kw: RFQILoss(3, 1, divergence="kl", rho=0.3, **kw), 5),
    "rfqi_chi2_k": (lambda **kw: RFQILoss(3, 1, divergence="chi2", rho=0.3, **kw), 5),
}


def _make(name: str, seed: int = 0, **extra):
    factory, k = CONFIGS[name]
    torch.manual_seed(seed)  # default network initialisation
    return factory(action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS, seed=seed, **_small_nets(), **extra), k


def _train_step(loss, opt, updater, td) -> TensorDict:
    out = loss(td)
    total = sum(v for key, v in out.items() if key.startswith("loss_"))
    opt.zero_grad()
    total.backward()
    opt.step()
    updater.step()
    return out


@pytest.mark.parametrize("name", list(CONFIGS))
def test_forward_contract(name: str) -> None:
    loss, k = _make(name)
    out = loss(_batch(16, k))
    expected = {"loss_vae", "loss_qvalue", "loss_actor", "pred_value", "target_value"}
    if name.startswith("rfqi"):
        expected.add("nominal_target_value")
    if name == "rfqi_tv_single":
        expected |= {"loss_dual", "dual_value", "tv_floor_value"}
    assert set(out.keys()) == expected
    for key, value in out.items():
        assert value.shape == () and torch.isfinite(value), key
    assert set(loss.in_keys) <= set(_batch(2, k).keys(True, True))


@pytest.mark.parametrize("name", list(CONFIGS))
def test_each_loss_reaches_only_its_networks(name: str) -> None:
    loss, k = _make(name)
    out = loss(_batch(16, k))
    owners = {
        "loss_vae": dict(loss.vae_network.named_parameters()),
        "loss_qvalue": dict(loss.qvalue_network_params.flatten_keys().items()),
        "loss_actor": dict(loss.actor_network_params.flatten_keys().items()),
    }
    if loss.__dict__.get("_modules", {}).get("dual_network") is not None:
        owners["loss_dual"] = dict(loss.dual_network.named_parameters())
    all_params = [p for group in owners.values() for p in group.values()]
    for key, params in owners.items():
        grads = torch.autograd.grad(out[key], all_params, retain_graph=True, allow_unused=True)
        own = {id(p) for p in params.values()}
        for p, g in zip(all_params, grads):
            if id(p) in own:
                assert g is not None and torch.isfinite(g).all(), key
            else:
                assert g is None or (g == 0).all(), f"{key} leaks into another network"
        assert any(g is not None and g.abs().sum() > 0 for p, g in zip(all_params, grads) if id(p) in own)


@pytest.mark.parametrize("name", ["fqi_single", "rfqi_tv_single", "rfqi_kl_k"])
def test_state_dict_round_trip_gives_identical_losses(name: str) -> None:
    loss, k = _make(name, seed=1)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    updater = SoftUpdate(loss, tau=0.05)
    for i in range(3):
        _train_step(loss, opt, updater, _batch(16, k, seed=i))
    state = loss.state_dict()
    other, _ = _make(name, seed=2)
    other.load_state_dict(state)
    td = _batch(16, k, seed=99)
    a, b = loss(td), other(td)
    for key in a.keys():
        assert torch.equal(a[key], b[key]), key
    obs = TensorDict({"observation": torch.randn(5, 3)}, [5])
    torch.testing.assert_close(loss.policy(seed=3)(obs.clone())["action"], other.policy(seed=3)(obs.clone())["action"])


def test_same_seed_same_numbers_and_different_seed_differs() -> None:
    outs = []
    for seed in (4, 4, 5):
        loss, k = _make("rfqi_chi2_k", seed=seed)
        opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
        updater = SoftUpdate(loss, tau=0.05)
        for i in range(2):
            out = _train_step(loss, opt, updater, _batch(16, k, seed=i))
        outs.append(out)
    assert all(torch.equal(outs[0][key], outs[1][key]) for key in outs[0].keys())
    assert not torch.equal(outs[0]["loss_qvalue"], outs[2]["loss_qvalue"])


def test_targets_and_terminal_masking() -> None:
    """With terminated transitions the target is the mapped reward only (no bootstrap)."""
    loss, _ = _make("fqi_single")
    td = _batch(8, terminated=True)
    r01 = (td["next", "reward"].squeeze(-1) - R_BOUNDS[0]) / (R_BOUNDS[1] - R_BOUNDS[0])
    torch.testing.assert_close(loss(td)["target_value"], r01.mean())

    loss, k = _make("rfqi_kl_k")
    td = _batch(8, k)
    td["next", "terminated_samples"] = torch.ones(8, k, 1, dtype=torch.bool)
    r01 = (td["next", "reward_samples"].squeeze(-1) - R_BOUNDS[0]) / (R_BOUNDS[1] - R_BOUNDS[0])
    expected = worst_case_expectation(r01, 0.3, "kl").mean()
    torch.testing.assert_close(loss(td)["target_value"], expected)

    # Non-terminal: the robust target lies below the nominal one and above gamma * 0 + min r.
    out = _make("rfqi_tv_k")[0](_batch(32, 5))
    assert out["target_value"] <= out["nominal_target_value"] + 1e-6


def test_per_sample_rho_matches_constant_and_is_checked() -> None:
    td = _batch(12, 5)
    const, _ = _make("rfqi_kl_k", seed=8)
    per, _ = _make("rfqi_kl_k", seed=8, per_sample_rho=True)
    td["rho"] = torch.full((12, 1), 0.3)
    torch.testing.assert_close(const(td)["target_value"], per(td)["target_value"])
    # A larger radius for some samples lowers the mean robust target.
    per2, _ = _make("rfqi_kl_k", seed=8, per_sample_rho=True)
    td2 = td.clone()
    td2["rho"][:6] = 2.0
    assert per2(td2)["target_value"] < const(td)["target_value"]
    assert "rho" in per.in_keys
    td["rho"][0] = -1.0
    with pytest.raises(ValueError, match="per-sample rho"):
        per(td)
    tv, _ = _make("rfqi_tv_single", per_sample_rho=True)
    td = _batch(12)
    td["rho"] = torch.full((12,), 1.5)
    with pytest.raises(ValueError, match="per-sample rho"):
        tv(td)
    td["rho"] = torch.full((12,), 0.3)
    assert torch.isfinite(tv(td)["loss_dual"])


def test_target_blocks_do_not_change_numbers() -> None:
    a, k = _make("rfqi_chi2_k", seed=6)
    b, _ = _make("rfqi_chi2_k", seed=6)
    b.target_block_rows = 7  # many small blocks instead of one
    td = _batch(16, k)
    torch.testing.assert_close(a(td)["target_value"], b(td)["target_value"], rtol=1e-6, atol=1e-6)


def test_bf16_target_is_close_to_float32() -> None:
    a, k = _make("rfqi_tv_k", seed=6)
    b, _ = _make("rfqi_tv_k", seed=6, target_bf16=True)
    td = _batch(16, k)
    out_a, out_b = a(td), b(td)
    assert out_b["target_value"].dtype == torch.float32
    assert not torch.equal(out_a["target_value"], out_b["target_value"])  # really ran in bf16
    torch.testing.assert_close(out_a["target_value"], out_b["target_value"], rtol=2e-2, atol=2e-2)


def test_set_keys_and_value_estimator() -> None:
    loss, k = _make("rfqi_tv_k")
    td = _batch(8, k)
    td.rename_key_("observation", "obs")
    td.rename_key_(("next", "observation_samples"), ("next", "obs_k"))
    loss.set_keys(observation="obs", observation_samples="obs_k")
    assert ("next", "obs_k") in loss.in_keys
    assert torch.isfinite(loss(td)["loss_qvalue"])
    loss.make_value_estimator(gamma=0.5)
    assert loss.gamma == 0.5 and loss.value_scale == 2.0
    with pytest.raises(ValueError, match="gamma"):
        loss.make_value_estimator(gamma=1.0)
    from torchrl.objectives.utils import ValueEstimators

    with pytest.raises(NotImplementedError):
        loss.make_value_estimator(ValueEstimators.GAE)


def test_bad_configurations_raise() -> None:
    nets = _small_nets()
    with pytest.raises(ValueError, match="single-sample RFQI supports divergence='tv' only"):
        RFQILoss(3, 1, divergence="kl", rho=0.1, sample_mode="single", action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS)
    with pytest.raises(ValueError, match="single-sample"):
        RFQILoss(3, 1, divergence="chi2", rho=0.1, sample_mode="single", action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS)
    with pytest.raises(ValueError, match="reward_bounds"):
        RFQILoss(3, 1, divergence="tv", rho=0.1, action_bounds=A_BOUNDS)
    with pytest.raises(ValueError, match="rho"):
        RFQILoss(3, 1, divergence="tv", rho=1.5, action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS)
    with pytest.raises(ValueError, match="rho"):
        RFQILoss(3, 1, divergence="kl", rho=0.0, action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS)
    with pytest.raises(ValueError, match="divergence"):
        RFQILoss(3, 1, divergence="w2", rho=0.1, action_bounds=A_BOUNDS, reward_bounds=R_BOUNDS)
    with pytest.raises(ValueError, match="action_bounds"):
        FQILoss(3, 2, action_bounds=A_BOUNDS, **nets)
    with pytest.raises(ValueError, match="high > low"):
        FQILoss(3, 1, action_bounds=([1.0], [-1.0]), **nets)
    with pytest.raises(ValueError, match="sample_mode"):
        FQILoss(3, 1, action_bounds=A_BOUNDS, sample_mode="many", **nets)


def test_bad_data_raises() -> None:
    loss, k = _make("rfqi_tv_k")
    with pytest.raises(KeyError, match="observation_samples"):
        loss(_batch(8))
    td = _batch(8, k)
    td["next", "reward_samples"][0, 0, 0] = 5.0  # above r_max = 0
    with pytest.raises(ValueError, match="outside reward_bounds"):
        loss(td)
    td = _batch(8, k)
    td["next", "reward_samples"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        loss(td)
    loss, _ = _make("fqi_single")
    td = _batch(8)
    td["observation"] = torch.randn(8, 4)
    with pytest.raises(ValueError, match="observation"):
        loss(td)
    for key, what in (("observation", "observations"), ("action", "actions"), (("next", "observation"), "next obs")):
        td = _batch(8)
        td[key][2, 0] = float("nan")
        with pytest.raises(ValueError, match=rf"{what}.* 1 NaN or inf"):
            loss(td)
    loss, k = _make("rfqi_tv_k")
    td = _batch(8, k)
    td["next", "observation_samples"][0, 1, 0] = float("inf")
    with pytest.raises(ValueError, match="K next-state samples"):
        loss(td)


def test_policy_reads_observation_writes_bounded_action() -> None:
    loss, _ = _make("rfqi_tv_single")
    policy = loss.policy(num_samples=7, seed=0)
    td = TensorDict({"observation": torch.randn(4, 6, 3)}, [4, 6])
    out = policy(td)
    assert out["action"].shape == (4, 6, 1)
    assert (out["action"] >= -2).all() and (out["action"] <= 2).all()
    again = loss.policy(num_samples=7, seed=0)(TensorDict({"observation": td["observation"]}, [4, 6]))
    torch.testing.assert_close(again["action"], out["action"])
    # float64 observations (MuJoCo) come back as float64 actions, same values.
    as64 = loss.policy(num_samples=7, seed=0)(TensorDict({"observation": td["observation"].double()}, [4, 6]))
    assert as64["action"].dtype == torch.float64
    torch.testing.assert_close(as64["action"].float(), out["action"])
    bad = td["observation"].clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        policy(TensorDict({"observation": bad}, [4, 6]))


# ---------------------------------------------------------------------------------------------
# A small problem with a known robust optimum: a discretised 1-D random walk
# s' = clip(s + sign(a) + w, 0, N - 1), w uniform on {-1, 0, 1} (K = 3 atoms), reward r(s') in [0, 1].
# Robust value iteration with worst_case_expectation over the same 3 atoms gives Q*; RFQI trained
# on offline data of that system must reach it, clearly closer than to the nominal Q.
N_STATES, GAMMA = 7, 0.8
NOISE = torch.tensor([-1, 0, 1])


def _chain_reward(sp: torch.Tensor) -> torch.Tensor:
    return 1.0 - (sp - 5).abs().float() / 6


def _chain_atoms(s: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    return (s.unsqueeze(-1) + d.unsqueeze(-1) + NOISE).clamp(0, N_STATES - 1)


def _robust_value_iteration(divergence: str | None, rho: float, global_floor: bool = False) -> torch.Tensor:
    """Q*[s, j] for actions j = (left, right); ``global_floor`` adds the TV atom m = min y (weight 0)."""
    s = torch.arange(N_STATES)
    q = torch.zeros(N_STATES, 2, dtype=torch.float64)
    for _ in range(300):
        v = q.max(-1).values
        y = torch.stack(
            [_chain_reward(sp).double() + GAMMA * v[sp] for sp in (_chain_atoms(s, torch.full((N_STATES,), d)) for d in (-1, 1))],
            1,
        )
        if divergence is None:
            q = y.mean(-1)
        elif global_floor:
            w = torch.cat([torch.full_like(y, 1 / 3), torch.zeros_like(y[..., :1])], -1)
            q = worst_case_expectation(torch.cat([y, y.min().expand_as(y[..., :1])], -1), rho, divergence, w)
        else:
            q = worst_case_expectation(y, rho, divergence)
    return q


def _chain_batch(k_samples: bool, g: torch.Generator, reps: int) -> TensorDict:
    s = torch.arange(N_STATES).repeat_interleave(2 * reps)
    d = torch.tensor([-1, 1]).repeat(N_STATES * reps)
    a = d * (0.5 + 0.5 * torch.rand(len(s), generator=g))
    sp = _chain_atoms(s, d)
    data = {"observation": s[:, None].float(), "action": a[:, None], ("next", "terminated"): torch.zeros(len(s), 1, dtype=torch.bool)}
    if k_samples:
        data[("next", "observation_samples")] = sp[..., None].float()
        data[("next", "reward_samples")] = _chain_reward(sp)[..., None]
    else:
        pick = sp[torch.arange(len(s)), torch.randint(0, 3, (len(s),), generator=g)]
        data[("next", "observation")] = pick[:, None].float()
        data[("next", "reward")] = _chain_reward(pick)[:, None]
    return TensorDict(data, [len(s)])


def _train_chain(divergence: str, rho: float, sample_mode: str, steps: int, reps: int) -> torch.Tensor:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    loss = RFQILoss(
        1,
        1,
        divergence=divergence,
        rho=rho,
        sample_mode=sample_mode,
        action_bounds=([-1.0], [1.0]),
        observation_bounds=([0.0], [N_STATES - 1.0]),
        reward_bounds=(0.0, 1.0),
        gamma=GAMMA,
        vae_network=ActionVAE(1, 1, hidden=(64, 64)),
        actor_network=PerturbationActor(1, 1, hidden=(64, 64)),
        qvalue_network=TwinCritic(1, 1, hidden=(64, 64)),
        seed=0,
    )
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    updater = SoftUpdate(loss, tau=0.1)
    for _ in range(steps):
        _train_step(loss, opt, updater, _chain_batch(sample_mode == "k_samples", g, reps))
    obs = torch.arange(N_STATES, dtype=torch.float32)[:, None] / 3 - 1  # normalised like the loss
    with torch.no_grad():
        return torch.stack(
            [loss.qvalue_network(obs, torch.full((N_STATES, 1), a)).mean(-1) for a in (-0.75, 0.75)], 1
        ).double()


@pytest.mark.parametrize(("divergence", "rho"), [("tv", 0.3), ("kl", 0.5), ("chi2", 1.0)])
def test_k_sample_rfqi_reaches_robust_optimum(divergence: str, rho: float) -> None:
    q_star = _robust_value_iteration(divergence, rho)
    q_nominal = _robust_value_iteration(None, 0.0)
    gap = (q_star - q_nominal).abs().max().item()
    assert gap > 1.0  # the robust problem is really different from the nominal one
    q = _train_chain(divergence, rho, "k_samples", steps=500, reps=2)
    err = (q - q_star).abs().max().item()
    assert err < 0.2 * gap, (err, gap)
    assert err < 0.25


def test_single_sample_tv_rfqi_reaches_robust_optimum() -> None:
    q_star = _robust_value_iteration("tv", 0.3, global_floor=True)
    q_nominal = _robust_value_iteration(None, 0.0)
    gap = (q_star - q_nominal).abs().max().item()
    assert gap > 1.0
    q = _train_chain("tv", 0.3, "single", steps=800, reps=6)
    err = (q - q_star).abs().max().item()
    assert err < 0.2 * gap, (err, gap)
    assert err < 0.25
