"""The stacked robust actor-critic (planners/actor_critic_stacked.py) and the planner's lean route."""

from __future__ import annotations

import pytest
import torch

from test_robust_planning import _ac_settings, _pendulum_gp
from torchrl_dr.planners import actor_critic_stacked as stacked_mod
from torchrl_dr.planners.actor_critic_stacked import fit_actor_critics_stacked
from torchrl_dr.planners.build import _actor_critic, fit_planner, load_planner, make_planner, make_policy, planner_key, \
    save_planner


def _acs(gp, sim, settings, seeds, tag="main"):
    return [_actor_critic(make_planner(gp, sim, settings, s), settings, s, tag) for s in seeds]


def _max_diff(a, b) -> float:
    sa, sb = a.loss.state_dict(), b.loss.state_dict()
    return max(float((v - sb[k]).abs().max()) for k, v in sa.items())


@pytest.mark.parametrize("kw", [dict(target="tv_s", rho=0.2), dict(divergence="kl", rho=0.3),
                                dict(target="gain", rho=0.3)])
def test_stacked_run_s_tracks_the_sequential_fit_with_seed_s(kw):
    """Run s draws its sequential fit's numbers: the same networks, floor and diagnostics to float rounding."""
    sim, gp = _pendulum_gp()
    settings = _ac_settings(**kw)
    seeds = [1, 5]
    sequential = _acs(gp, sim, settings, seeds)
    seq_hist = [ac.fit() for ac in sequential]
    acs = _acs(gp, sim, settings, seeds)
    rng = torch.get_rng_state()
    hists = fit_actor_critics_stacked(acs)
    assert torch.equal(rng, torch.get_rng_state())  # the caller's global stream is untouched
    for ref, ac, hr, h in zip(sequential, acs, seq_hist, hists):
        assert _max_diff(ref, ac) < 1e-5  # measured ~3e-8 after 24 updates
        assert h.updates == hr.updates == 24 and len(h.model_return) == len(hr.model_return) == 3
        torch.testing.assert_close(torch.tensor(h.mean_value), torch.tensor(hr.mean_value), rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(torch.tensor(h.model_return), torch.tensor(hr.model_return), rtol=1e-4, atol=1e-2)
        assert ac.floor == pytest.approx(ref.floor, abs=1e-4)
    assert _max_diff(acs[0], acs[1]) > 1e-3  # the runs are their seeds' runs, not copies
    assert sim.num_queries == 0


def test_killed_stacked_fit_resumes_bit_identically(tmp_path):
    sim, gp = _pendulum_gp()
    settings = _ac_settings(target="tv_s", rho=0.2)
    full = _acs(gp, sim, settings, [2, 3])
    fit_actor_critics_stacked(full)

    class Killed(Exception):
        pass

    real, calls = stacked_mod.save_atomic, []

    def dying_save(state, path):
        real(state, path)
        calls.append(path)
        if len(calls) == 2:  # killed right after the checkpoint at update 16 of 24
            raise Killed

    path = tmp_path / "ac.pt"
    stacked_mod.save_atomic = dying_save
    try:
        with pytest.raises(Killed):
            fit_actor_critics_stacked(_acs(gp, sim, settings, [2, 3]), checkpoint_path=path, checkpoint_every=8)
    finally:
        stacked_mod.save_atomic = real
    resumed = _acs(gp, sim, settings, [2, 3])
    hists = fit_actor_critics_stacked(resumed, checkpoint_path=path, checkpoint_every=8)
    for a, b in zip(full, resumed):
        for key, value in a.loss.state_dict().items():
            assert torch.equal(value, b.loss.state_dict()[key]), key
        assert a.floor == b.floor
    assert all(h.updates == 24 and len(h.model_return) == 3 for h in hists)
    with pytest.raises(ValueError, match="written for other runs"):
        fit_actor_critics_stacked(_acs(gp, sim, settings, [2, 4]), checkpoint_path=path, checkpoint_every=8)


def test_the_lean_price_rule_stacks_its_candidates_and_chooses_as_sacloss_does(tmp_path):
    """Nominal + every radius of the grid in one stacked fit (delta: two groups), the same choice as one by one."""
    sim, gp = _pendulum_gp()
    settings = _ac_settings(target="delta", radius_rule="price", radius_grid=[0.2, 0.5], rho=0.2)
    lean = dict(settings, actor_critic=dict(settings["actor_critic"], update_impl="lean"))
    ref, ref_info = fit_planner(gp, sim, settings, seed=0)
    planner, info = fit_planner(gp, sim, lean, seed=0, work_dir=tmp_path)
    assert info["rho"] == ref_info["rho"]
    for k, v in ref_info["model_returns"].items():
        assert info["model_returns"][k] == pytest.approx(v, abs=1e-2)
    # two stacked trainings: the nominal fit (K atoms) and the delta candidates (2 d_s + 3 atoms)
    assert sorted(p.name for p in tmp_path.glob("*.pt")) == ["ac_nominal_lean.pt", "ac_rho0.2+rho0.5_lean.pt"]
    obs = sim.sample_state_space(16, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(make_policy(planner, lean, 0)(obs), make_policy(ref, settings, 0)(obs), rtol=0, atol=1e-3)
    save_planner(planner, info, tmp_path)
    _, loaded = load_planner(gp, sim, lean, 0, tmp_path)
    assert torch.equal(loaded(obs), make_policy(planner, lean, 0)(obs))
    # the key: at the default, that of settings written before the field existed; a new one for the lean maths
    old = dict(settings, actor_critic={k: v for k, v in settings["actor_critic"].items() if k != "update_impl"})
    assert settings["actor_critic"]["update_impl"] == "sacloss" and planner_key(settings) == planner_key(old)
    assert planner_key(lean) != planner_key(settings)


def test_bad_stacks_raise_naming_the_difference():
    sim, gp = _pendulum_gp()
    settings = _ac_settings()
    a = _acs(gp, sim, settings, [0])[0]
    other = dict(settings, actor_critic=dict(settings["actor_critic"], batch_size=8))
    b = _acs(gp, sim, other, [1])[0]
    with pytest.raises(ValueError, match="batch_size"):
        fit_actor_critics_stacked([a, b])
    with pytest.raises(ValueError, match="at least one"):
        fit_actor_critics_stacked([])
    with pytest.raises(ValueError, match="planner of its own"):
        fit_actor_critics_stacked([a, _actor_critic(a.planner, settings, 3, "main")])
    with pytest.raises(ValueError, match="checkpoint_every"):
        fit_actor_critics_stacked([a], checkpoint_every=-1)


def test_update_impl_is_checked_up_front_naming_the_key():
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from torchrl_dr.config import register_configs, validate

    register_configs()
    conf = str(Path(__file__).resolve().parent.parent / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["experiment=smoke", "algo.mvr_rfvi.route=actor_critic",
                                                       "algo.mvr_rfvi.actor_critic.update_impl=lean"])
        validate(cfg)
        bad = compose(config_name="config", overrides=["experiment=smoke", "algo.mvr_rfvi.actor_critic.update_impl=fast"])
    with pytest.raises(ValueError, match=r"algo.mvr_rfvi.actor_critic.update_impl='fast' is not valid"):
        validate(bad)
