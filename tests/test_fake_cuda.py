"""``device`` honoured by every stage, checked on the CPU with a fake CUDA device (``tests/fake_cuda.py``).

The harness makes "CUDA" tensors that compute on the CPU but refuse what a GPU refuses (a
CPU/CUDA mix in one op, a CPU generator for a CUDA draw, ``numpy()`` of a CUDA tensor) and
refuses ``torch.save`` of CUDA tensors (artefacts must be device-free). Under it:

* the harness itself is checked (it must be able to fail);
* the GP keeps its data, Cholesky factors, weights (K + lambda I)^-1 y and hyperparameters on
  the device and predicts there, bit for bit as on the CPU (the harness computes on the CPU);
* MVR's candidate pool, V and sigma^2 live on the device, and the run equals the CPU run;
* the learned env ``GPModelEnv`` steps on the GP's device (observations, rewards, K samples);
* the greedy / CEM / actor-critic planners' values and actions, and the radius rules, compute
  on the device;
* a CPU tensor handed to a device model (or the reverse) raises a ``ValueError`` naming the
  tensors and devices, before any work;
* the MVR and planner stages, and every stage of the reduced smoke pipeline, run with
  ``device=cuda`` (each stage named), and what they save loads on the CPU;
* the CUDA tests of ``tests/test_device.py`` (skipped without a GPU) pass under the harness.

The harness checks placement, not GPU numerics: tests/test_device.py's CUDA tests do that on
a machine with a GPU.
"""

from __future__ import annotations

import copy
import csv
import inspect
import math

import pytest
import torch
from tensordict import TensorDict

import tests.test_device as dev_tests
from tests.fake_cuda import fake_cuda, is_fake_cuda
from tests.test_robust_planning import _pendulum_gp

CUDA = torch.device("cuda", 0)


def _on_cuda(*tensors: torch.Tensor) -> bool:
    return all(is_fake_cuda(t) and t.device == CUDA for t in tensors)


# ---------------------------------------------------------------- the harness can fail
def test_the_harness_refuses_what_a_gpu_refuses(tmp_path):
    with fake_cuda():
        x, y = torch.ones(3, device="cuda"), torch.ones(3)
        assert x.device == CUDA and (x + 1).device == CUDA and (x * torch.tensor(2.0)).device == CUDA
        with pytest.raises(RuntimeError, match="Expected all tensors to be on the same device"):
            x + y
        with pytest.raises(RuntimeError, match="Expected a 'cuda' device type for generator"):
            torch.randn(3, device="cuda", generator=torch.Generator().manual_seed(0))
        g = torch.Generator(device="cuda").manual_seed(0)
        assert isinstance(g, torch.Generator) and torch.randn(2, device="cuda", generator=g).device == CUDA
        with pytest.raises(TypeError, match="can't convert cuda:0 device type tensor to numpy"):
            x.numpy()
        with pytest.raises(RuntimeError, match="artefacts must be device-free"):
            torch.save({"x": x}, tmp_path / "x.pt")
        torch.save({"x": x.cpu()}, tmp_path / "x.pt")
        back = x.cpu()
        assert back.device.type == "cpu" and not is_fake_cuda(back)
        back += 1
        assert float(x.sum()) == 3.0  # .cpu() is a copy, as on a GPU
        net = torch.nn.Linear(2, 1)
        weight = net.weight
        opt = torch.optim.Adam(net.parameters(), lr=0.1)
        net.to("cuda")  # as on a GPU the parameters keep their identity: an optimiser built before follows
        net(torch.ones(4, 2, device="cuda")).sum().backward()
        opt.step()
        assert net.weight is weight and isinstance(weight, torch.nn.Parameter)
        assert _on_cuda(net.weight, net.bias, net.weight.grad, opt.state[weight]["exp_avg"])
        with pytest.raises(RuntimeError, match="same device"):
            net(torch.ones(4, 2))
    assert torch.load(tmp_path / "x.pt", weights_only=True)["x"].device.type == "cpu"


# ---------------------------------------------------------------- the GP
def _more_data(sim, n=12, seed=5):
    g = torch.Generator().manual_seed(seed)
    lo, hi = sim.state_bounds
    s = lo + (hi - lo) * torch.rand(n, 2, generator=g, dtype=lo.dtype)
    a = torch.rand(n, 1, generator=g, dtype=lo.dtype) * 4 - 2
    return s, a, sim.query(s, a)


def test_gp_data_factors_weights_and_hyperparameters_live_on_the_device():
    sim, gp_cpu = _pendulum_gp()
    s, a, s2 = _more_data(sim)
    q = sim.sample_state_space(40, generator=torch.Generator().manual_seed(1))
    qa = torch.rand(40, 1, generator=torch.Generator().manual_seed(2), dtype=q.dtype) * 4 - 2
    with fake_cuda():
        gp = copy.deepcopy(gp_cpu).to("cuda")
        gp.add_transitions(s.cuda(), a.cuda(), s2.cuda())  # the incremental block Cholesky update
        w, (scaled, sq), c = gp._mean_weights()
        held = {"X": gp.train_inputs, "Y": gp.train_targets, "L": gp.cholesky, "jitter": gp._jitter,
                "alpha = K^-1 y": w, "scaled X": scaled, "|scaled X|^2": sq, "c": c,
                "lengthscales": gp.lengthscales, "signal_std": gp.signal_std, "noise_std": gp.noise_std}
        assert [k for k, t in held.items() if not _on_cuda(t)] == []
        assert gp.device == CUDA
        mean_d, std_d = gp.predict(q.cuda(), qa.cuda())
        mean_fast, _ = gp.predict(q.cuda(), qa.cuda(), return_std=False)  # the tiled mean-only path
        var_d = gp.posterior_var(gp.normalize_input(q.cuda(), qa.cuda()))
        assert _on_cuda(mean_d, std_d, mean_fast, var_d)
        state = gp.cpu().state_dict()  # device-free
        mean_d, std_d, mean_fast, var_d = (t.cpu() for t in (mean_d, std_d, mean_fast, var_d))
    gp_cpu.add_transitions(s, a, s2)
    mean_c, std_c = gp_cpu.predict(q, qa)
    assert torch.equal(mean_d, mean_c) and torch.equal(std_d, std_c)  # the harness computes on the CPU
    assert torch.equal(mean_fast, gp_cpu.predict(q, qa, return_std=False)[0])
    assert torch.equal(var_d, gp_cpu.posterior_var(gp_cpu.normalize_input(q, qa)))
    assert torch.equal(state["_extra_state"]["L"], gp_cpu.state_dict()["_extra_state"]["L"])


def test_gp_hyperparameter_fit_runs_on_the_device():
    sim, gp_cpu = _pendulum_gp(20)
    fit_c = copy.deepcopy(gp_cpu).fit_hyperparameters(iterations=3)
    with fake_cuda():
        gp = copy.deepcopy(gp_cpu).to("cuda")
        fit_d = gp.fit_hyperparameters(iterations=3)
        assert _on_cuda(fit_d["lengthscales"], fit_d["signal_std"], gp.lengthscales, gp.cholesky)
        fit_d = {k: v.cpu() for k, v in fit_d.items()}
    assert all(torch.allclose(fit_d[k], fit_c[k], rtol=1e-10, atol=0) for k in ("lengthscales", "signal_std"))


def test_gp_refuses_tensors_from_another_device_naming_them():
    sim, gp_cpu = _pendulum_gp()
    s, a, s2 = _more_data(sim, 4)
    with fake_cuda():
        gp = copy.deepcopy(gp_cpu).to("cuda")
        with pytest.raises(ValueError, match=r"normalize_input computes on cuda:0, got state on cpu, action on cpu"):
            gp.predict(s, a)
        with pytest.raises(ValueError, match=r"normalize_input computes on cuda:0, got action on cpu"):
            gp.predict(s.cuda(), a)
        x = gp_cpu.normalize_input(s, a)
        y = gp_cpu.normalize_delta(s, s2)
        for call, match in ((lambda: gp.posterior(x), "posterior computes on cuda:0, got x on cpu"),
                            (lambda: gp.posterior_var(x), "posterior_var computes on cuda:0, got x on cpu"),
                            (lambda: gp.add_data(x.cuda(), y), r"training data\) computes on cuda:0, got y on cpu"),
                            (lambda: gp.whitened_cross_covariance(x), "got x on cpu"),
                            (lambda: gp.normalize_delta(s.cuda(), s2), "got next_state on cpu")):
            with pytest.raises(ValueError, match=match):
                call()
        n = gp.num_train
        with pytest.raises(ValueError, match=r"GPDynamicsModel.normalize_input computes on cpu, got state on cuda:0"):
            gp_cpu.predict(s.cuda(), a.cuda())
        assert gp.num_train == n  # refused before any work


# ---------------------------------------------------------------- MVR
def test_mvr_candidates_and_their_variance_live_on_the_device_and_match_the_cpu_run():
    from torchrl_dr.collectors import MVRCollector
    from torchrl_dr.envs import make_simulator
    from torchrl_dr.models import GPDynamicsModel

    def run(device):
        sim = make_simulator("pendulum")
        gp = GPDynamicsModel.from_simulator(sim, hyperparams="pendulum").to(device)
        col = MVRCollector(sim, gp, 12, num_candidates=128, pool_dtype=torch.float64, refine_top=2, refine_steps=2,
                           seed=0, progress=False)
        seen = []
        orig = col._score

        def score(sigma2):  # the candidates' variance, where MVR scores them
            seen.append(sigma2.device)
            return orig(sigma2)

        col._score = score
        gp = col.run()
        return col, gp, sim, seen

    col_c, gp_c, _, _ = run("cpu")
    with fake_cuda():
        col, gp, sim, seen = run("cuda")
        assert col.device == CUDA and seen and all(d == CUDA for d in seen)
        assert _on_cuda(col.pool, col._pool_scaled[0], col._V, col._sigma2, col.candidate_variance, col.weights,
                        gp.cholesky, gp.train_inputs)
        tr = col.transitions
        assert tr["observation"].device.type == "cpu" and not is_fake_cuda(tr["observation"])
        assert sim.num_queries == 12
        gp_state = gp.cpu().state_dict()
    assert torch.equal(tr["observation"], col_c.transitions["observation"])
    assert torch.equal(tr["action"], col_c.transitions["action"])
    assert col.max_sigma_trace == col_c.max_sigma_trace
    assert torch.equal(gp_state["_extra_state"]["L"], gp_c.state_dict()["_extra_state"]["L"])


# ---------------------------------------------------------------- the learned env
@pytest.mark.parametrize("kw", [dict(mode="mean"), dict(mode="sample", num_samples=3, include_model_std=True,
                                                        project_to_state_box=True)], ids=["mean", "sample-K"])
def test_gp_model_env_steps_on_the_gps_device_with_the_cpu_numbers(kw):
    from torchrl_dr.envs import GPModelEnv

    sim, gp_cpu = _pendulum_gp()
    actions = torch.rand(6, 4, 1, generator=torch.Generator().manual_seed(3)) * 4 - 2

    def roll(env, act_device):
        td = env.reset(TensorDict({}, [4]))
        out = []
        for t in range(6):
            td.set("action", actions[t].to(act_device))
            td = env.step(td)
            out.append(td["next"].clone())
            td = td["next"].exclude("reward", "done", "terminated", "truncated")
        return out

    cpu = roll(GPModelEnv(gp_cpu, sim, seed=0, **kw), "cpu")
    with fake_cuda():
        gp = copy.deepcopy(gp_cpu).to("cuda")
        env = GPModelEnv(gp, sim, seed=0, **kw)
        assert env.device == CUDA and _on_cuda(env.noise_std)
        steps = roll(env, "cuda")
        leaves = [t for s in steps for t in s.values(include_nested=True, leaves_only=True)]
        assert leaves and all(_on_cuda(t) for t in leaves)
        nxt, rew = env.mean_transition(steps[0]["observation"], actions[0].cuda())
        assert _on_cuda(nxt, rew)
        with pytest.raises(ValueError, match=r"GPModelEnv steps on the GP's device cuda:0, got observation on cpu"):
            env._step(TensorDict({"observation": torch.zeros(4, 2), "action": torch.zeros(4, 1)}, [4]))
        with pytest.raises(ValueError, match=r"GPModelEnv device='cpu' is not the GP's device 'cuda:0'"):
            GPModelEnv(gp, sim, seed=0, device="cpu", **kw)
        steps = [s.cpu() for s in steps]
    for a, b in zip(steps, cpu, strict=True):
        assert all(torch.equal(a[k], b[k]) for k in b.keys(include_nested=True, leaves_only=True))


# ---------------------------------------------------------------- the planners and the radius rules
@pytest.mark.parametrize("kw", [dict(), dict(radius_rule="calibrated"), dict(target="delta", rho=0.3),
                                dict(value="mlp", mlp_hidden=[8], mlp_epochs=1)],
                         ids=["greedy-kl", "greedy-calibrated", "greedy-delta", "greedy-mlp"])
def test_greedy_planner_values_and_actions_on_the_device_equal_the_cpu_fit(kw):
    from torchrl_dr.planners import fit_planner, make_policy

    sim, gp_cpu = _pendulum_gp()
    settings = dev_tests._planner_settings(**kw)
    cpu, info_c = fit_planner(gp_cpu, sim, settings, seed=1)
    obs = sim.sample_state_space(16, generator=torch.Generator().manual_seed(3)).double()
    with fake_cuda():
        planner, info = fit_planner(copy.deepcopy(gp_cpu).cuda(), sim, settings, seed=1)
        assert planner.device == CUDA and _on_cuda(planner.actions)
        values = planner.value(obs.cuda())
        q = planner.q_values(obs.cuda(), generator=torch.Generator().manual_seed(0))
        act_policy = make_policy(planner, settings, 1)
        act_d = act_policy(obs.float().cuda())
        act_h = act_policy(obs.float())  # a CPU observation: moved once by the policy, action back on the CPU
        assert _on_cuda(values, q, act_d) and act_h.device.type == "cpu" and not is_fake_cuda(act_h)
        with pytest.raises(ValueError, match=r"q_values computes on the planner's device cuda:0, got states on cpu"):
            planner.q_values(obs)
        with pytest.raises(ValueError, match="computes on cuda:0, got states on cpu"):
            planner.value(obs)
        state = planner.state_dict()
        assert not any(is_fake_cuda(t) for t in dev_tests._tensors(state))
        values, q, act_d = values.cpu(), q.cpu(), act_d.cpu()
    assert info["final_mean_target"] == info_c["final_mean_target"]
    assert torch.equal(values, cpu.value(obs))
    assert torch.equal(q, cpu.q_values(obs, generator=torch.Generator().manual_seed(0)))
    assert torch.equal(act_d, make_policy(cpu, settings, 1)(obs.float())) and torch.equal(act_h, act_d)


def test_cem_planner_scores_and_actions_on_the_device():
    from torchrl_dr.planners import ModelCEMPolicy, fit_planner

    sim, gp_cpu = _pendulum_gp()
    settings = dev_tests._planner_settings(route="cem")
    cpu, _ = fit_planner(gp_cpu, sim, settings, seed=0)
    obs = sim.sample_state_space(4, generator=torch.Generator().manual_seed(0)).double()
    seqs = torch.rand(4, 5, 3, 1, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 4 - 2
    with fake_cuda():
        planner, _ = fit_planner(copy.deepcopy(gp_cpu).cuda(), sim, settings, seed=0)
        cem = ModelCEMPolicy(planner, horizon=3, num_candidates=8, iterations=2)
        scores = cem.scores(obs.cuda(), seqs.cuda())
        act = cem(obs.float().cuda())
        assert _on_cuda(scores, act, cem._discounts)
        with pytest.raises(ValueError, match=r"scores computes on the planner's device cuda:0, got states on cpu"):
            cem.scores(obs, seqs.cuda())
        scores, act = scores.cpu(), act.cpu()
    cem_c = ModelCEMPolicy(cpu, horizon=3, num_candidates=8, iterations=2)
    assert torch.equal(scores, cem_c.scores(obs, seqs)) and torch.equal(act, cem_c(obs.float()))


def test_actor_critic_planner_networks_values_and_actions_on_the_device(tmp_path):
    from torchrl_dr.planners import fit_planner, make_policy

    sim, gp_cpu = _pendulum_gp()
    settings = dev_tests._planner_settings(route="actor_critic")
    obs = sim.sample_state_space(8, generator=torch.Generator().manual_seed(3))
    with fake_cuda():
        planner, info = fit_planner(copy.deepcopy(gp_cpu).cuda(), sim, settings, seed=0, work_dir=tmp_path)
        ac = planner.actor_critic
        assert ac.device == CUDA and math.isfinite(info["final_mean_target"])
        params = list(ac.loss.parameters())
        assert params and all(_on_cuda(p) for p in params)
        act = make_policy(planner, settings, 0)(obs.cuda())
        value = planner.value(obs.double().cuda())
        assert _on_cuda(act, value)
        low, high = sim.action_bounds
        act = act.cpu()
    assert ((act >= low) & (act <= high)).all()


def test_radius_rules_compute_on_the_device_and_refuse_a_mix():
    from torchrl_dr.theory.radius import (CalibratedRadius, bayesian_beta, calibrated_radius, gaussian_divergence,
                                          radius_coverage)

    sim, gp_cpu = _pendulum_gp()
    s = sim.sample_state_space(32, generator=torch.Generator().manual_seed(0))
    a = torch.zeros(32, 1)
    beta = bayesian_beta(0.05, 2)
    rule_c = CalibratedRadius(gp_cpu, beta, noise_std=0.02)
    rho_c = rule_c(s, a)
    mean_c = gp_cpu.predict(s, a)[0]
    cov_c = radius_coverage(s, mean_c, 0.01, rho_c)
    with fake_cuda():
        gp = copy.deepcopy(gp_cpu).cuda()
        rule = CalibratedRadius(gp, beta, noise_std=0.02)
        rho = rule(s.cuda(), a.cuda())
        assert _on_cuda(rule.noise_var, rho)
        assert rule.global_radius(s.cuda(), a.cuda()) == rule_c.global_radius(s, a)
        mean = gp.predict(s.cuda(), a.cuda())[0]
        assert radius_coverage(s.cuda(), mean, 0.01, rho) == cov_c
        assert _on_cuda(gaussian_divergence(s.cuda(), mean, 0.01), calibrated_radius(rho[:, None], rule.noise_var, 1.0))
        with pytest.raises(ValueError, match="mean_p is on cpu, mean_q on cuda:0"):
            gaussian_divergence(s, mean, 0.01)
        with pytest.raises(ValueError, match="noise_var is on cpu"):
            calibrated_radius(rho[:, None], torch.tensor([0.01]), 1.0)
        with pytest.raises(ValueError, match="rho is on cpu"):
            radius_coverage(s.cuda(), mean, 0.01, rho_c)
        with pytest.raises(ValueError, match="normalize_input computes on cuda:0, got state on cpu"):
            rule(s, a)
        rho = rho.cpu()
    assert torch.equal(rho, rho_c)


# ---------------------------------------------------------------- the stages and the pipeline
def test_mvr_and_planner_stages_put_the_gp_and_the_planner_on_the_configured_device(tmp_path):
    from torchrl_dr.config import ModelConfig, PlannerConfig
    from torchrl_dr.models import GPDynamicsModel
    from torchrl_dr.pipeline import stages
    from torchrl_dr.planners import RobustFittedValueIteration

    seen: dict[str, set] = {"gp": set(), "planner": set()}
    posterior, q_values = GPDynamicsModel.posterior, RobustFittedValueIteration.q_values

    def spy_posterior(self, x, *a, **k):
        seen["gp"].add(str(x.device))
        return posterior(self, x, *a, **k)

    def spy_q(self, states, *a, **k):
        seen["planner"].add(str(states.device))
        return q_values(self, states, *a, **k)

    settings = PlannerConfig(**{k: v for k, v in dev_tests._planner_settings().items() if k not in ("cem", "actor_critic")})
    outs = {}
    for device in ("cpu", "cuda"):
        mvr, planner = tmp_path / f"mvr_{device}", tmp_path / f"planner_{device}"
        mvr.mkdir()
        planner.mkdir()
        with fake_cuda() if device == "cuda" else torch.no_grad():
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(GPDynamicsModel, "posterior", spy_posterior)
                mp.setattr(RobustFittedValueIteration, "q_values", spy_q)
                stages.mvr_stage(stages.MVRStageConfig(env=dev_tests.ENV, model=ModelConfig(),
                                                       collector=dev_tests.SMOKE_COLLECTOR, seed=0,
                                                       device=device))(mvr, tmp_path / f"w_{device}")
                stages.planner_stage(mvr, stages.PlannerStageConfig(planner=settings, env=dev_tests.ENV, seed=4,
                                                                    device=device))(planner, tmp_path / f"wp_{device}")
        outs[device] = (mvr, planner)
    assert seen == {"gp": {"cpu", "cuda:0"}, "planner": {"cpu", "cuda:0"}}
    for name in ("model.pt", "transitions.pt"):
        dev_tests._assert_device_free(outs["cuda"][0] / name)
    dev_tests._assert_device_free(outs["cuda"][1] / "planner.pt")
    from torchrl_dr.checkpointing import load_tensors

    for name in ("model.pt", "transitions.pt"):  # computed on the CPU under the harness: the same bytes' tensors
        a, b = load_tensors(outs["cpu"][0] / name), load_tensors(outs["cuda"][0] / name)
        assert all(torch.equal(x, y) for (_, x), (_, y) in zip(dev_tests._tensors(a), dev_tests._tensors(b),
                                                                strict=True))
    a, b = load_tensors(outs["cpu"][1] / "planner.pt"), load_tensors(outs["cuda"][1] / "planner.pt")
    assert torch.equal(a["value"]["values"], b["value"]["values"])


def test_every_stage_of_the_smoke_pipeline_runs_with_device_cuda(tmp_path):
    """device=cuda: each stage (named) computes under the fake device and is keyed with it; the
    whole run never mixes a CPU and a CUDA tensor and saves device-free artefacts."""
    from torchrl_dr.pipeline.runner import run_pipeline

    methods = "eval.methods=[FQI,RFQI,MVR+FQI,MVR+RFQI,MVR+RFVI,SAC,zero-action]"
    with fake_cuda():
        out = run_pipeline(dev_tests._compose([methods, "device=cuda", f"artefact_dir={tmp_path / 'art'}"]),
                           tmp_path / "run", log=lambda m: None)
    with open(out["results"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {"FQI", "RFQI", "MVR+FQI", "MVR+RFQI", "MVR+RFVI", "SAC", "zero-action"} <= {r["method"] for r in rows}
    assert all(math.isfinite(float(r["return"])) for r in rows)
    import json

    keys = {}
    for d in (tmp_path / "art").iterdir():
        if d.is_dir() and (d / "meta.json").exists():
            keys[d.name.rsplit("-", 1)[0]] = json.loads((d / "meta.json").read_text())["key"]
    on_device = ("mvr", "behavior_model", "baseline_true", "offline_fqi", "offline_rfqi", "offline_mvr_fqi",
                 "offline_mvr_rfqi", "planner_mvr_rfvi", "evaluation")
    assert set(on_device) <= set(keys), sorted(keys)
    assert [s for s in on_device if keys[s].get("device") != "cuda"] == []
    for path in (tmp_path / "art").rglob("*.pt"):
        dev_tests._assert_device_free(path)


# ---------------------------------------------------------------- test_device's CUDA tests, on the fake device
def _cuda_tests():
    out = []
    for name, fn in inspect.getmembers(dev_tests, inspect.isfunction):
        marks = [m for m in getattr(fn, "pytestmark", []) if m.name == "skipif" and m.kwargs.get("reason") == "needs CUDA"]
        if not name.startswith("test_") or not marks:
            continue
        params = [m for m in getattr(fn, "pytestmark", []) if m.name == "parametrize"]
        if params:
            argname, values = params[0].args[0], params[0].args[1]
            out += [pytest.param(fn, {argname: v}, id=f"{name}[{i}]") for i, v in enumerate(values)]
        else:
            out.append(pytest.param(fn, {}, id=name))
    return out


CUDA_TESTS = _cuda_tests()
SLOW = {"test_reduced_smoke_pipeline_runs_on_cuda", "test_mvr_and_planner_stages_run_on_cuda_in_the_pipeline"}


@pytest.mark.parametrize("fn, kwargs", [p for p in CUDA_TESTS if p.id.split("[")[0] not in SLOW])
def test_the_cuda_tests_pass_on_the_fake_device(fn, kwargs, tmp_path):
    if "tmp_path" in inspect.signature(fn).parameters:
        kwargs = {**kwargs, "tmp_path": tmp_path}
    with fake_cuda():
        fn(**kwargs)


def test_every_cuda_test_of_test_device_is_covered():
    names = {p.id.split("[")[0] for p in CUDA_TESTS}
    assert len(names) >= 8 and "test_planner_fit_on_cuda_matches_the_cpu_fit_and_reloads_on_the_cpu" in names


def test_sac_on_the_learned_env_on_the_device_equals_the_cpu_run_and_resumes(tmp_path):
    """The behaviour policy's stage: SAC's networks and the learned env both on the device (the
    harness draws the actor's samples from the CPU generator, so the run equals the CPU run); the
    checkpoint is device-free and a resumed run reaches the same actor."""
    from torchrl_dr.envs import GPModelEnv
    from torchrl_dr.trainers.sac import train_sac

    sim, gp_cpu = _pendulum_gp()
    kw = dict(num_envs=4, init_random_steps=40, frames_per_batch=8, batch_size=16, buffer_size=400, hidden=[16, 16])
    obs = sim.sample_state_space(8, generator=torch.Generator().manual_seed(0))

    def actions(actor, device):
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return actor(TensorDict({"observation": obs.to(device)}, [8]))["action"].cpu()

    torch.manual_seed(0)
    actor_c, info_c = train_sac(GPModelEnv(gp_cpu, sim, seed=0), 120, **kw)
    act_c = actions(actor_c, "cpu")
    with fake_cuda():
        class Killed(Exception):
            pass

        def kill_after_72(msg):  # "SAC <steps>/<total> steps, ...": the process dies after a checkpoint
            if int(msg.split()[1].split("/")[0]) >= 72:
                raise Killed

        runs = []
        for ck, progress in ((None, None), (tmp_path / "ck.pt", kill_after_72), (tmp_path / "ck.pt", None)):
            torch.manual_seed(0)
            env = GPModelEnv(copy.deepcopy(gp_cpu).cuda(), sim, seed=0)
            assert env.device == CUDA
            try:
                actor, info = train_sac(env, 120, checkpoint_path=ck, checkpoint_every=32, device="cuda",
                                        progress=progress, **kw)
            except Killed:
                runs.append(None)
                continue
            assert all(_on_cuda(p) for p in actor.parameters())
            runs.append((actions(actor, "cuda"), info))
        assert runs[1] is None
        blob = torch.load(tmp_path / "ck.pt", weights_only=True)
        assert not any(is_fake_cuda(t) for _, t in dev_tests._tensors(blob))
    assert torch.equal(runs[0][0], act_c) and runs[0][1]["updates"] == info_c["updates"]
    assert torch.equal(runs[2][0], act_c)  # killed at 64 steps and resumed: the uninterrupted run


@pytest.mark.parametrize("name, args", [
    ("bench_mvr", ["--queries", "6", "--long-queries", "8", "--candidates", "32", "--device", "cuda"]),
    ("bench_model_env", ["--train", "30", "--batch", "8", "--min-time", "0.01", "--repeats", "1", "--device", "cuda"]),
])
def test_benchmarks_take_device_cuda_and_print_one_json_object(name, args, capfd, monkeypatch):
    import json
    import runpy
    import sys

    from tests.test_benchmarks import BENCH

    monkeypatch.setattr(sys, "argv", [str(BENCH / f"{name}.py"), *args])
    threads = torch.get_num_threads()
    try:
        with fake_cuda():
            runpy.run_path(str(BENCH / f"{name}.py"), run_name="__main__")
    finally:
        torch.set_num_threads(threads)
    out = capfd.readouterr().out
    assert out.count("\n") == 1
    res = json.loads(out)
    assert res["device"] == "cuda" and res["gpu"] == "fake CUDA (the CPU)"
