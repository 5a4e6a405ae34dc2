"""The ``device`` setting: rejected up front when unavailable, absent from CPU artefact keys, honoured on CUDA.

On a CPU-only machine ``device=cuda`` must fail in ``validate`` (before any directory or
artefact exists) with a message naming the key and the value; ``device=cpu`` must leave every
artefact key as it was before the setting existed (the MVR and planner keys included) and the
CPU numbers unchanged. The CUDA tests (skipped without a GPU) train and evaluate a reduced smoke
pipeline with ``device=cuda``, run MVR (the GP and the collector's V / sigma^2 on the GPU) and
the planners (value function, GP calls, targets, policies on the GPU) against their CPU runs,
and check that what they save is device-free (it loads on the CPU).
"""

from __future__ import annotations

import copy
import csv
import math
from collections import OrderedDict
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_dr.checkpointing import load_tensors, tensors_to
from torchrl_dr.config import (
    CollectorConfig,
    EnvConfig,
    ModelConfig,
    PlannerConfig,
    register_configs,
    validate,
    validate_device,
)
from torchrl_dr.envs import SimulatorEnv, make_simulator
from torchrl_dr.modules import OnDevice, on_device
from torchrl_dr.pipeline import stages
from torchrl_dr.pipeline.artefacts import config_hash
from torchrl_dr.pipeline.runner import run_pipeline
from torchrl_dr.planners.build import planner_key

from tests.test_robust_planning import _pendulum_gp, _settings

ROOT = Path(__file__).resolve().parent.parent
CONF = str(ROOT / "conf")
register_configs()
NO_CUDA = not torch.cuda.is_available()


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=smoke", *overrides])


def _files(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*")) if path.exists() else []


BAD_DEVICES = [
    ("gpu", "device='gpu' is not a valid torch device string"),
    ("cuda:x", "device='cuda:x' is not a valid torch device string"),
    ("meta", "device='meta' names device type 'meta'; expected one of ['cpu', 'cuda', 'mps']"),
    ("cuda:99", "device='cuda:99' needs CUDA" if NO_CUDA else "device='cuda:99' names CUDA device 99"),
]


@pytest.mark.parametrize("value, message", BAD_DEVICES, ids=[v for v, _ in BAD_DEVICES])
def test_bad_device_is_rejected_before_any_work(tmp_path, value, message):
    cfg = _compose([f"device={value}", f"artefact_dir={tmp_path / 'artefacts'}"])
    with pytest.raises(ValueError) as err:
        run_pipeline(cfg, tmp_path / "run", log=lambda msg: pytest.fail(f"work started: {msg}"))
    assert message in str(err.value)
    assert _files(tmp_path) == []


@pytest.mark.skipif(not NO_CUDA, reason="this machine has CUDA")
def test_cuda_without_cuda_fails_fast_with_the_key_and_value(tmp_path):
    cfg = _compose(["device=cuda", f"artefact_dir={tmp_path / 'artefacts'}"])
    with pytest.raises(ValueError, match=r"device='cuda' needs CUDA, which is not available on this machine"):
        validate(cfg)
    with pytest.raises(ValueError, match=r"device='cuda' needs CUDA"):
        run_pipeline(cfg, tmp_path / "run", log=lambda msg: pytest.fail(f"work started: {msg}"))
    assert _files(tmp_path) == []


def test_cpu_is_accepted_and_adds_nothing_to_artefact_keys():
    validate(_compose(["device=cpu"]))
    assert _compose([]).device == "cpu"  # the default
    assert validate_device("cpu") == torch.device("cpu")
    assert stages.device_key("cpu") == {}
    assert stages.device_key(torch.device("cpu")) == {}
    assert stages.device_key("cuda:1") == {"device": "cuda:1"}
    with pytest.raises(ValueError, match="device=3 is not a device"):
        validate_device(3)


def test_on_device_is_the_identity_on_the_cpu_and_moves_keys_otherwise():
    policy = torch.nn.Identity()
    assert on_device(policy, "cpu") is policy

    class Double(torch.nn.Module):
        def forward(self, td):
            td.set("action", 2 * td.get("observation"))
            return td

    td = TensorDict({"observation": torch.ones(3, 2), "other": torch.zeros(3)}, [3])
    wrapped = OnDevice(Double(), "cpu")
    out = wrapped(td)
    assert out is td and torch.equal(td["action"], 2 * torch.ones(3, 2)) and "other" in td.keys()


@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
def test_reduced_smoke_pipeline_runs_on_cuda(tmp_path):
    """MVR, SAC on the model and on P^o, both datasets, FQI / RFQI (the state-sample floor's
    buffers follow the loss) and their MVR forms, evaluation, on CUDA."""
    methods = "eval.methods=[FQI,RFQI,MVR+FQI,MVR+RFQI,SAC,zero-action]"
    cpu = run_pipeline(_compose([methods, f"artefact_dir={tmp_path / 'cpu'}"]), tmp_path / "cpu_run", log=lambda m: None)
    gpu = run_pipeline(_compose([methods, "device=cuda", f"artefact_dir={tmp_path / 'gpu'}"]), tmp_path / "gpu_run",
                       log=lambda m: None)
    with open(gpu["results"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["method"] for r in rows} == {"FQI", "RFQI", "MVR+FQI", "MVR+RFQI", "SAC", "zero-action"}
    assert all(math.isfinite(float(r["return"])) for r in rows)
    names = lambda root: {p.name.split("-")[0]: p.name for p in root.iterdir() if p.is_dir()}  # noqa: E731
    on_cpu, on_gpu = names(tmp_path / "cpu"), names(tmp_path / "gpu")
    for stage in ("mvr", "behavior_model", "baseline_true", "offline_fqi", "offline_mvr_fqi", "evaluation"):
        assert on_cpu[stage] != on_gpu[stage]  # computed on the device: its own key
    actor = stages.load_sac_actor(next((tmp_path / "gpu").glob("baseline_true-*")), stages.build_simulator(
        {"name": "pendulum"}), "cuda")
    assert next(actor.parameters()).is_cuda
    assert len(cpu["stages"]) == len(gpu["stages"])


def test_lean_sac_off_the_cpu_is_refused_before_any_work():
    from torchrl_dr.envs import make_simulator
    from torchrl_dr.trainers.sac import train_sac

    sim = make_simulator("pendulum")
    env = SimulatorEnv(sim, seed=0)
    with pytest.raises(ValueError, match=r"update_impl='lean' runs on the CPU only, got device='cuda'"):
        train_sac(env, 10, update_impl="lean", device="cuda")
    assert sim.num_queries == 0


# ---------------------------------------------------------------- MVR and the planners on a device
ENV = EnvConfig()  # pendulum
SMOKE_COLLECTOR = CollectorConfig(budget=20, num_candidates=200)


def _plain(node):
    return OmegaConf.to_container(node, resolve=True)


def _planner_settings(**kw):
    """test_robust_planning's small planner settings, with small actor-critic ones and checkpoints every 2 backups."""
    base = _settings(checkpoint_every=2)
    base["actor_critic"].update(updates=24, num_envs=4, updates_per_round=2, batch_size=16,
                                init_random_transitions=16, log_every=8, hidden=[16, 16], checkpoint_every=8)
    base.update(kw)
    return base


def _tensors(obj, where="state"):
    """(path, tensor) of every tensor inside nested dicts / lists / tuples."""
    if isinstance(obj, torch.Tensor):
        return [(where, obj)]
    if isinstance(obj, dict):
        return [t for k, v in obj.items() for t in _tensors(v, f"{where}.{k}")]
    if isinstance(obj, (list, tuple)):
        return [t for i, v in enumerate(obj) for t in _tensors(v, f"{where}[{i}]")]
    return []


def _assert_device_free(path: Path) -> None:
    """The file loads without ``map_location`` and holds CPU tensors only."""
    blob = torch.load(path, weights_only=True)
    on_other = [name for name, t in _tensors(blob) if t.device.type != "cpu"]
    assert not on_other, f"{path.name} holds tensors off the CPU: {on_other[:5]}"


def test_cpu_mvr_and_planner_keys_are_those_without_a_device(tmp_path):
    """device=cpu: the MVR and planner artefacts are keyed exactly as before the setting existed."""
    cfg = _compose(["eval.methods=[MVR+FVI]", "device=cpu", f"artefact_dir={tmp_path / 'art'}"])
    assert stages.MVRStageConfig.from_config(cfg).device == "cpu"
    assert stages.PlannerStageConfig.from_config(cfg, "mvr_fvi", 0).device == "cpu"
    run_pipeline(cfg, tmp_path / "run", log=lambda m: None)
    env_cfg, seed = _plain(cfg.env), int(cfg.seed)
    model = {k: v for k, v in _plain(cfg.model).items() if k != "mean_kernel"}  # a later setting, left out at tiled
    legacy_mvr = {"env": env_cfg, "seed": seed, "model": model, "collector": _plain(cfg.collector)}
    legacy_planner = {"mvr": config_hash(legacy_mvr), "planner": planner_key(_plain(cfg.algo.mvr_fvi)), "seed": seed}
    names = {p.name for p in (tmp_path / "art").iterdir() if p.is_dir()}
    assert f"mvr-{config_hash(legacy_mvr)}" in names
    assert f"planner_mvr_fvi-{config_hash(legacy_planner)}" in names


def test_mvr_stage_on_the_cpu_device_is_plain_mvr_and_saves_cpu_tensors(tmp_path):
    """The stage's device handling changes nothing on the CPU: the same GP, bit for bit, as a plain
    MVR run with the stage's seed, and the same transitions."""
    from torchrl_dr.collectors import MVRCollector
    from torchrl_dr.models import GPDynamicsModel

    config = stages.MVRStageConfig(env=ENV, model=ModelConfig(), collector=SMOKE_COLLECTOR, seed=3, device="cpu")
    (tmp_path / "out").mkdir()
    meta = stages.mvr_stage(config)(tmp_path / "out", tmp_path)
    sim = stages.build_simulator(ENV)
    model = GPDynamicsModel.from_simulator(sim, hyperparams=sim.name)
    col = MVRCollector(sim, model, 20, num_candidates=200, seed=stages.stage_seed(3, "mvr"), progress=False)
    assert col.device == torch.device("cpu")
    expected = col.run().state_dict()
    saved = load_tensors(tmp_path / "out" / "model.pt")
    flat_saved, flat_expected = _tensors(saved), _tensors(expected)
    assert [n for n, _ in flat_saved] == [n for n, _ in flat_expected]
    assert all(torch.equal(a, b) for (_, a), (_, b) in zip(flat_saved, flat_expected, strict=True))
    assert torch.equal(load_tensors(tmp_path / "out" / "transitions.pt")["observation"],
                       col.transitions["observation"])
    assert meta["queries"] == 20 and meta["max_sigma_last"] == col.max_sigma_trace[-1]
    _assert_device_free(tmp_path / "out" / "model.pt")
    assert stages.load_gp_model(tmp_path / "out", ENV, "cpu").device == torch.device("cpu")


def test_planner_stage_on_the_cpu_device_is_the_plain_fit_and_its_policy_is_not_wrapped(tmp_path):
    from torchrl_dr.planners import fit_planner, make_policy

    mvr = tmp_path / "mvr"
    mvr.mkdir()
    stages.mvr_stage(stages.MVRStageConfig(env=ENV, model=ModelConfig(), collector=SMOKE_COLLECTOR, seed=0))(mvr, tmp_path)
    settings = PlannerConfig(**{k: v for k, v in _planner_settings().items() if k not in ("cem", "actor_critic")})
    config = stages.PlannerStageConfig(planner=settings, env=ENV, seed=4, device="cpu")
    out = tmp_path / "planner"
    out.mkdir()
    stages.planner_stage(mvr, config)(out, tmp_path / "work")
    record = stages.as_record(settings)
    plain, _ = fit_planner(stages.load_gp_model(mvr, ENV), stages.build_simulator(ENV), record, 4)
    saved = load_tensors(out / "planner.pt")
    assert torch.equal(saved["value"]["values"], plain.value.values) and saved["floor"] == plain.floor
    _assert_device_free(out / "planner.pt")
    policy = stages.load_planner_policy(out, mvr, ENV, settings, 4, "cpu")
    assert on_device(policy, "cpu") is policy
    obs = stages.build_simulator(ENV).sample_state_space(8, generator=torch.Generator().manual_seed(1))
    td = policy(TensorDict({"observation": obs}, [8]))
    assert torch.equal(td["action"], make_policy(plain, record, 4)(obs))


def test_tensors_to_returns_cpu_containers_as_they_are_and_moves_nested_tensors():
    net = torch.nn.Linear(2, 1).state_dict()  # an OrderedDict with _metadata
    state = {"net": net, "pair": (torch.zeros(2), 3), "list": [torch.ones(1), "x"], "none": None, "f": 1.5}
    assert tensors_to(state, "cpu") is state
    assert tensors_to(state, torch.device("cpu"))["net"] is net
    moved = tensors_to(state, "meta")
    assert moved is not state and state["pair"][0].device.type == "cpu"  # the original is untouched
    assert all(t.device.type == "meta" for _, t in _tensors(moved))
    assert isinstance(moved["net"], OrderedDict) and moved["net"]._metadata == net._metadata
    assert isinstance(moved["pair"], tuple) and moved["pair"][1] == 3 and moved["list"][1] == "x"
    assert moved["none"] is None and moved["f"] == 1.5


@pytest.mark.parametrize("value", ["grid", "mlp"])
def test_planner_to_moves_every_tensor_and_the_value_function(value):
    """``RobustFittedValueIteration.to`` leaves no tensor behind (checked on the data-free meta device)."""
    from torchrl_dr.planners import make_planner

    sim, gp = _pendulum_gp()
    assert gp.device == torch.device("cpu")
    planner = make_planner(gp, sim, _planner_settings(value=value, mlp_hidden=[8], mlp_epochs=1), seed=0)
    assert planner.device == torch.device("cpu")
    planner._floor_sample = torch.zeros(3, 2, dtype=torch.float64)
    planner._visited = torch.zeros(3, 2, dtype=torch.float64)
    assert planner.to("meta") is planner and planner.device == torch.device("meta")
    held = [(k, v) for k, v in vars(planner).items() if isinstance(v, torch.Tensor)]
    held += [(f"{k}[{i}]", t) for k, v in vars(planner).items() if isinstance(v, tuple)
             for i, t in enumerate(v) if isinstance(t, torch.Tensor)]
    assert {"noise_std", "actions", "_box[0]", "_box[2]", "_floor_sample", "_visited"} <= {k for k, _ in held}
    assert all(t.device.type == "meta" for _, t in held), [k for k, t in held if t.device.type != "meta"]
    if value == "grid":
        assert planner.value.device.type == "meta"
        assert all(getattr(planner.value, n).device.type == "meta"
                   for n in ("low", "high", "periodic", "num_points", "cells", "strides", "values", "_corners"))
    else:
        assert all(p.device.type == "meta" for p in planner.value.parameters())
        assert planner.value.low.device.type == "meta"


def test_planner_from_gp_refuses_a_device_other_than_the_gps():
    from torchrl_dr.planners import GridValueFunction, planner_from_gp

    sim, gp = _pendulum_gp()
    lo, hi = sim.state_bounds
    vf = GridValueFunction(lo, hi, [5, 5], periodic_dims=sim.angle_dims)
    assert planner_from_gp(gp, sim, vf, num_actions=3, device="cpu").device == torch.device("cpu")
    with pytest.raises(ValueError, match=r"device='meta' is not the GP's device 'cpu'; move the model there"):
        planner_from_gp(gp, sim, vf, num_actions=3, device="meta")


# ---------------------------------------------------------------- the same on CUDA (skipped without a GPU)
@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
def test_mvr_collector_on_cuda_matches_the_cpu_run():
    """float64 V: the GPU picks the CPU's points (same CPU-drawn pools), its GP agrees to rounding."""
    from torchrl_dr.collectors import MVRCollector
    from torchrl_dr.models import GPDynamicsModel

    runs = {}
    for dev in ("cpu", "cuda"):
        sim = make_simulator("pendulum")
        gp = GPDynamicsModel.from_simulator(sim, hyperparams="pendulum").to(dev)
        col = MVRCollector(sim, gp, 15, num_candidates=256, pool_dtype=torch.float64, seed=0, progress=False)
        assert col.device.type == dev and col._V.device.type == dev and col.candidate_variance.device.type == dev
        runs[dev] = (col.run(), col, sim)
    (gp_c, col_c, _), (gp_g, col_g, sim_g) = runs["cpu"], runs["cuda"]
    assert sim_g.num_queries == 15 and gp_g.device.type == "cuda"
    tr_c, tr_g = col_c.transitions, col_g.transitions
    assert tr_g["observation"].device.type == "cpu"  # the transitions live beside the CPU simulator
    assert torch.equal(tr_c["observation"], tr_g["observation"]) and torch.equal(tr_c["action"], tr_g["action"])
    assert torch.allclose(torch.tensor(col_c.max_sigma_trace), torch.tensor(col_g.max_sigma_trace), rtol=1e-9)
    s = sim_g.sample_state_space(64, generator=torch.Generator().manual_seed(1))
    a = torch.rand(64, 1, generator=torch.Generator().manual_seed(2)) * 4 - 2
    for return_std in (False, True):  # the tiled mean-only path and the direct one
        m_c, sd_c = gp_c.predict(s, a, return_std=return_std)
        m_g, sd_g = gp_g.predict(s.cuda(), a.cuda(), return_std=return_std)
        assert m_g.device.type == "cuda" and torch.allclose(m_c, m_g.cpu(), atol=1e-5)
        if return_std:
            assert torch.allclose(sd_c, sd_g.cpu(), atol=1e-5)
    # float32 V (the default): it runs on the GPU and ends with a GP as sure as the CPU's
    sim = make_simulator("pendulum")
    col32 = MVRCollector(sim, GPDynamicsModel.from_simulator(sim, hyperparams="pendulum").cuda(), 15,
                         num_candidates=256, seed=0, progress=False)
    col32.run()
    assert col32.model.num_train == 15 and math.isfinite(col32.max_sigma_trace[-1])
    assert col32.max_sigma_trace[0] == pytest.approx(col_c.max_sigma_trace[0], rel=1e-6)


@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
def test_mvr_stage_on_cuda_saves_a_device_free_gp_that_loads_on_the_cpu(tmp_path):
    runs = {}
    for dev in ("cpu", "cuda"):
        out = tmp_path / dev
        out.mkdir()
        config = stages.MVRStageConfig(env=ENV, model=ModelConfig(), collector=SMOKE_COLLECTOR, seed=0, device=dev)
        runs[dev] = (out, stages.mvr_stage(config)(out, tmp_path / f"work_{dev}"))
    (out_c, meta_c), (out_g, meta_g) = runs["cpu"], runs["cuda"]
    for name in ("model.pt", "transitions.pt"):
        _assert_device_free(out_g / name)
    assert meta_g["queries"] == meta_c["queries"] == 20
    assert meta_g["max_sigma_first"] == pytest.approx(meta_c["max_sigma_first"], rel=1e-6)
    assert meta_g["max_sigma_last"] == pytest.approx(meta_c["max_sigma_last"], rel=0.25)
    gp_g, gp_c = stages.load_gp_model(out_g, ENV), stages.load_gp_model(out_c, ENV)  # on the CPU
    assert gp_g.device.type == "cpu" and gp_g.num_train == 20
    tr_c, tr_g = load_tensors(out_c / "transitions.pt"), load_tensors(out_g / "transitions.pt")
    s = stages.build_simulator(ENV).sample_state_space(32, generator=torch.Generator().manual_seed(0))
    a = torch.zeros(32, 1)
    mean_g, std_g = gp_g.predict(s, a)
    assert torch.isfinite(mean_g).all() and torch.isfinite(std_g).all()
    if torch.equal(tr_c["action"], tr_g["action"]):  # the same picks (float32 V may rarely flip a near-tie)
        assert torch.allclose(mean_g, gp_c.predict(s, a)[0], atol=1e-4)
    on_gpu = stages.load_gp_model(out_g, ENV, "cuda")
    assert on_gpu.device.type == "cuda"
    assert torch.allclose(on_gpu.predict(s.cuda(), a.cuda())[0].cpu(), mean_g, atol=1e-5)


CUDA_PLANNERS = [dict(), dict(target="tv_s", rho=0.2), dict(robust=False), dict(radius_rule="calibrated"),
                 dict(epistemic_beta=2.0), dict(divergence="chi2"), dict(value="mlp", mlp_hidden=[16], mlp_epochs=1),
                 dict(target="action", rho=0.3), dict(target="delta", rho=0.3), dict(target="gain", rho=0.3)]


@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
@pytest.mark.parametrize("kw", CUDA_PLANNERS, ids=lambda kw: "-".join(f"{k}={v}" for k, v in kw.items()) or "kl")
def test_planner_fit_on_cuda_matches_the_cpu_fit_and_reloads_on_the_cpu(tmp_path, kw):
    """The same CPU-drawn states and noise: V, the targets and the greedy Q agree with the CPU fit;
    the saved planner holds CPU tensors and reloads beside a CPU GP."""
    from torchrl_dr.planners import fit_planner, load_planner, make_policy, save_planner

    sim, gp = _pendulum_gp()
    gp_gpu = copy.deepcopy(gp).cuda()
    settings = _planner_settings(**kw)
    cpu, info_c = fit_planner(gp, sim, settings, seed=1)
    gpu, info_g = fit_planner(gp_gpu, sim, settings, seed=1, work_dir=tmp_path / "work")
    assert gpu.device.type == "cuda" and gpu.actions.device.type == "cuda" and sim.num_queries == 0
    for f in (tmp_path / "work").glob("*.pt"):
        _assert_device_free(f)
    tol = dict(rtol=1e-3, atol=1e-3) if kw.get("value") == "mlp" else dict(rtol=1e-9, atol=1e-9)
    assert info_g["final_mean_target"] == pytest.approx(info_c["final_mean_target"], rel=tol["rtol"], abs=tol["atol"])
    obs = sim.sample_state_space(32, generator=torch.Generator().manual_seed(3)).double()
    v_gpu = gpu.value(obs.cuda())
    assert v_gpu.device.type == "cuda" and torch.allclose(v_gpu.cpu(), cpu.value(obs), **tol)
    z = torch.randn(1, 3, 4, 2, generator=torch.Generator().manual_seed(4), dtype=torch.float64).expand(32, -1, -1, -1)
    q_c, q_g = cpu.q_values(obs, noise=z), gpu.q_values(obs.cuda(), noise=z.cuda())
    assert q_g.device.type == "cuda" and torch.allclose(q_g.cpu(), q_c, **tol)
    act_g = make_policy(gpu, settings, 1)(obs.float())  # CPU observations: actions come back on the CPU
    assert act_g.device.type == "cpu" and act_g.shape == (32, 1)
    top2 = q_c.topk(2, dim=-1).values
    clear = (top2[:, 0] - top2[:, 1]) > 1e-2  # states whose greedy action is not a near-tie
    assert torch.equal(act_g[clear], make_policy(cpu, settings, 1)(obs.float())[clear])
    save_planner(gpu, info_g, tmp_path)
    _assert_device_free(tmp_path / "planner.pt")
    back, policy = load_planner(gp, sim, settings, 1, tmp_path)  # a CPU GP: a CPU planner
    assert back.device.type == "cpu"
    assert torch.allclose(back.value(obs), v_gpu.cpu(), rtol=1e-6, atol=1e-6)
    assert policy(obs.float()).shape == (32, 1)


@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
def test_cem_scores_and_policy_state_rollouts_run_on_cuda():
    from torchrl_dr.planners import ModelCEMPolicy, fit_planner

    sim, gp = _pendulum_gp()
    settings = _planner_settings(route="cem", policy_state_fraction=0.5, policy_refresh_every=2, policy_rollouts=2)
    gpu, info = fit_planner(copy.deepcopy(gp).cuda(), sim, settings, seed=0)
    assert math.isfinite(info["final_mean_target"]) and gpu._visited.device.type == "cuda"
    cpu, _ = fit_planner(gp, sim, _planner_settings(route="cem"), seed=0)
    cpu.value.load_state_dict(gpu.value.state_dict())  # the same V on both sides
    obs = sim.sample_state_space(6, generator=torch.Generator().manual_seed(0)).double()
    seqs = torch.rand(6, 5, 3, 1, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 4 - 2
    cem_c, cem_g = ModelCEMPolicy(cpu, horizon=3), ModelCEMPolicy(gpu, horizon=3)
    assert torch.allclose(cem_g.scores(obs.cuda(), seqs.cuda()).cpu(), cem_c.scores(obs, seqs), atol=1e-9)
    act = cem_g(obs.float())
    low, high = sim.action_bounds
    assert act.device.type == "cpu" and ((act >= low) & (act <= high)).all()


@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
@pytest.mark.parametrize("kw", [dict(), dict(target="tv_s", rho=0.2), dict(target="delta", rho=0.3),
                                dict(target="gain", rho=0.3)])
def test_actor_critic_route_trains_on_cuda_resumes_and_reloads_on_the_cpu(tmp_path, kw):
    from torchrl_dr.planners import fit_planner, load_planner, make_policy, save_planner

    sim, gp = _pendulum_gp()
    settings = _planner_settings(route="actor_critic", **kw)
    gpu, info = fit_planner(copy.deepcopy(gp).cuda(), sim, settings, seed=0, work_dir=tmp_path / "work")
    ac = gpu.actor_critic
    assert ac.device.type == "cuda" and next(ac.loss.parameters()).device.type == "cuda"
    assert math.isfinite(info["final_mean_target"]) and sim.num_queries == 0
    obs = sim.sample_state_space(16, generator=torch.Generator().manual_seed(3))
    act = make_policy(gpu, settings, 0)(obs)
    low, high = sim.action_bounds
    assert act.device.type == "cpu" and ((act >= low) & (act <= high)).all()
    assert torch.equal(act, make_policy(gpu, settings, 0)(obs))
    checkpoint = tmp_path / "work" / "ac_main.pt"
    _assert_device_free(checkpoint)
    assert "cuda_rng" in torch.load(checkpoint, weights_only=True)
    # resuming from the checkpoint (its CUDA generator state included) reaches the same networks
    again, _ = fit_planner(copy.deepcopy(gp).cuda(), sim, settings, seed=0, work_dir=tmp_path / "work")
    assert torch.equal(make_policy(again, settings, 0)(obs), act)
    (tmp_path / "art").mkdir()
    save_planner(gpu, info, tmp_path / "art")
    _assert_device_free(tmp_path / "art" / "planner.pt")
    _, on_cpu = load_planner(gp, sim, settings, 0, tmp_path / "art")
    assert torch.allclose(on_cpu(obs), act, atol=1e-5)


@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
@pytest.mark.parametrize("name", ["pendulum", "cartpole", "reacher"])
def test_simulator_rewards_work_on_cuda_tensors(name):
    """The planners evaluate the known reward on device tensors (actions outside the box are clipped there)."""
    sim = make_simulator(name)
    g = torch.Generator().manual_seed(0)
    s = sim.sample_state_space(64, generator=g)
    s2 = sim.sample_state_space(64, generator=g)
    a = 3 * (2 * torch.rand(64, sim.action_dim, generator=g) - 1)
    for dtype in (torch.float32, torch.float64):
        args = [t.to(dtype) for t in (s, a, s2)]
        r_cpu = sim.reward(*args)
        r_gpu = sim.reward(*(t.cuda() for t in args))
        assert r_gpu.device.type == "cuda" and r_gpu.dtype == dtype
        assert torch.allclose(r_gpu.cpu(), r_cpu, rtol=1e-5, atol=1e-5)


@pytest.mark.skipif(NO_CUDA, reason="needs CUDA")
def test_mvr_and_planner_stages_run_on_cuda_in_the_pipeline(tmp_path):
    """device=cuda: MVR and both planners run on the GPU, under keys with the device; the planner
    artefact reloads on the CPU."""
    methods = "eval.methods=[MVR+RFVI,MVR+FVI]"
    cfg = _compose([methods, "device=cuda", f"artefact_dir={tmp_path / 'gpu'}"])
    gpu = run_pipeline(cfg, tmp_path / "gpu_run", log=lambda m: None)
    with open(gpu["results"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {"MVR+RFVI", "MVR+FVI"} <= {r["method"] for r in rows}
    assert all(math.isfinite(float(r["return"])) for r in rows)
    env_cfg, seed = _plain(cfg.env), int(cfg.seed)
    mvr_key = {"env": env_cfg, "seed": seed, "model": _plain(cfg.model), "collector": _plain(cfg.collector),
               "device": "cuda"}
    mvr_dir = tmp_path / "gpu" / f"mvr-{config_hash(mvr_key)}"
    planner_dir = tmp_path / "gpu" / "planner_mvr_rfvi-{}".format(config_hash(
        {"mvr": config_hash(mvr_key), "planner": planner_key(_plain(cfg.algo.mvr_rfvi)), "seed": seed,
         "device": "cuda"}))
    assert mvr_dir.is_dir() and planner_dir.is_dir()
    _assert_device_free(mvr_dir / "model.pt")
    _assert_device_free(planner_dir / "planner.pt")
    p_config = stages.PlannerStageConfig.from_config(cfg, "mvr_rfvi", stages.stage_seed(seed, "planner", "mvr_rfvi"))
    assert p_config.device == "cuda"
    policy = stages.load_planner_policy(planner_dir, mvr_dir, env_cfg, p_config.planner, p_config.seed, "cpu")
    obs = stages.build_simulator(env_cfg).sample_state_space(8, generator=torch.Generator().manual_seed(0))
    on_cpu = policy(TensorDict({"observation": obs}, [8]))["action"]
    on_gpu = on_device(stages.load_planner_policy(planner_dir, mvr_dir, env_cfg, p_config.planner, p_config.seed,
                                                  "cuda"), "cuda")(TensorDict({"observation": obs}, [8]))["action"]
    low, high = stages.build_simulator(env_cfg).action_bounds
    assert on_gpu.device.type == "cpu" and ((on_cpu >= low) & (on_cpu <= high)).all()
