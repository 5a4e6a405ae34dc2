"""The typed stage configs: built from the hydra config at the runner's edge, recording what the keys hash.

The artefact keys are built by the runner from the plain config slices; the stages read typed,
frozen dataclasses and record (``method.json``) plain dicts made from them. These tests pin that
the two agree, so splitting the stages changed no key, no record and no hash.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_dr import config as schema
from torchrl_dr.config import METHOD_LABELS, PLANNER_LABELS, register_configs
from torchrl_dr.envs import SimulatorEnv
from torchrl_dr.pipeline import stages

ROOT = Path(__file__).resolve().parent.parent
register_configs()


@pytest.fixture(scope="module")
def cfg():
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=smoke"])


def _plain(node):
    return OmegaConf.to_container(node, resolve=True)


def test_stage_configs_are_typed_and_frozen(cfg):
    built = [
        stages.MVRStageConfig.from_config(cfg),
        stages.SACStageConfig.from_config(cfg, cfg.behavior.sac.model_steps, 7),
        stages.DatasetStageConfig.from_config(cfg, 0.5, 4, 7),
        stages.OfflineStageConfig.from_config(cfg, "rfqi", 7),
        stages.PlannerStageConfig.from_config(cfg, "mvr_rfvi", 7),
        stages.EvaluationStageConfig.from_config(cfg),
    ]
    mvr, sac, ds, off, plan, ev = built
    assert isinstance(mvr.env, schema.EnvConfig) and isinstance(mvr.collector, schema.CollectorConfig)
    assert isinstance(mvr.collector.budget, int) and mvr.collector.budget == cfg.collector.budget
    assert isinstance(sac.sac, schema.SACConfig) and sac.steps == cfg.behavior.sac.model_steps and sac.device == "cpu"
    assert isinstance(ds.dataset, schema.DatasetConfig) and (ds.epsilon, ds.k_samples) == (0.5, 4)
    assert isinstance(off.method, schema.MethodConfig) and isinstance(off.algo, schema.AlgoConfig)
    assert off.method.divergence == cfg.algo.rfqi.divergence and isinstance(off.algo.lr, float)
    assert isinstance(plan.planner, schema.PlannerConfig) and isinstance(plan.planner.cem, schema.CEMConfig)
    assert ev.episodes == cfg.eval.episodes
    for c in built:
        with pytest.raises(dataclasses.FrozenInstanceError):
            c.seed = 1


def test_records_of_the_typed_configs_equal_the_slices_the_keys_hash(cfg):
    off = stages.OfflineStageConfig.from_config(cfg, "mvr_rfqi", 0)
    assert stages.as_record(off.method) == _plain(cfg.algo.mvr_rfqi)
    runner_algo = {k: v for k, v in _plain(cfg.algo).items() if k not in METHOD_LABELS and k not in PLANNER_LABELS}
    assert stages.algo_record(off.algo) == runner_algo
    assert list(stages.algo_record(off.algo)) == list(runner_algo)  # the same JSON in method.json
    assert stages.as_record(off.env) == _plain(cfg.env)
    plan = stages.PlannerStageConfig.from_config(cfg, "mvr_fvi", 0)
    assert stages.as_record(plan.planner) == _plain(cfg.algo.mvr_fvi)
    # build_loss reads the typed config and the plain record alike
    a = stages.build_loss(off.method, off.algo, off.env, 0)
    b = stages.build_loss(_plain(cfg.algo.mvr_rfqi), runner_algo, _plain(cfg.env), 0)
    assert type(a) is type(b) and a.rho == b.rho and a.divergence == b.divergence


def test_mpc_settings_are_checked_against_the_schema(cfg):
    sim = stages.build_simulator(OmegaConf.to_object(cfg.env))
    env = SimulatorEnv(sim, seed=0)
    typed = stages.make_mpc_policy(env, OmegaConf.to_object(cfg.behavior.mpc))
    plain = stages.make_mpc_policy(env, _plain(cfg.behavior.mpc))
    assert typed.queries_per_step == plain.queries_per_step
    with pytest.raises(TypeError, match="horizon"):
        stages.make_mpc_policy(env, {"horizon": 3})
    with pytest.raises(TypeError, match="expected a config dataclass or a mapping"):
        stages.build_simulator("pendulum")


@pytest.mark.parametrize("impl", ["sacloss", "lean"])
def test_sac_stage_passes_its_update_impl(cfg, impl, monkeypatch, tmp_path):
    """behavior.sac.update_impl reaches train_sac (the lean path: 1.6-2x the SAC updates/s on the CPU)."""
    import torch

    from torchrl_dr.pipeline.stages import behaviour

    seen = {}

    def fake_train_sac(env, steps, **kw):
        seen.update(kw)
        raise RuntimeError("stop after the call")

    monkeypatch.setattr(behaviour, "train_sac", fake_train_sac)
    cfg = cfg.copy()
    cfg.behavior.sac.update_impl = impl
    config = stages.SACStageConfig.from_config(cfg, 10, 0)
    sim = stages.build_simulator(OmegaConf.to_container(cfg.env))
    stage = stages.sac_stage(lambda: (SimulatorEnv(sim, seed=0), sim), config)
    with pytest.raises(RuntimeError, match="stop after the call"):
        stage(tmp_path, tmp_path)
    assert seen["update_impl"] == impl
    assert torch.initial_seed() == 0  # the stage seeded torch before training


def test_sac_update_impl_is_checked(cfg):
    cfg = cfg.copy()
    cfg.behavior.sac.update_impl = "fast"
    with pytest.raises(ValueError, match=r"behavior.sac.update_impl='fast' is not valid; expected one of \['sacloss', 'lean'\]"):
        schema.validate(cfg)
    cfg.behavior.sac.update_impl = "lean"
    cfg.device = "cuda"
    with pytest.raises(ValueError, match="update_impl='lean' runs on the CPU only"):
        schema._validate_choices(cfg)  # validate() calls it; on a CPU-only machine its CUDA check fails first


def test_mvr_stage_resumed_from_its_checkpoint_counts_every_query(cfg, tmp_path, monkeypatch):
    """A run killed inside MVR resumes from the collector's checkpoint: the artefact records the whole
    budget (not only the queries this process made) and equals the uninterrupted one."""
    import torch

    from torchrl_dr.collectors import MVRCollector

    config = dataclasses.replace(stages.MVRStageConfig.from_config(cfg),
                                 collector=dataclasses.replace(schema.CollectorConfig(), budget=60,
                                                               num_candidates=128))
    full = tmp_path / "full"
    full.mkdir()
    meta_full = stages.mvr_stage(config)(full, tmp_path / "full_work")

    run = MVRCollector.run

    def killed_after_30(self):  # "SIGKILL" once the checkpoint after 25 rounds is on disk
        for i, _ in enumerate(self):
            if i == 29:
                raise KeyboardInterrupt
        return run(self)

    out, work = tmp_path / "out", tmp_path / "work"
    out.mkdir()
    work.mkdir()
    monkeypatch.setattr(MVRCollector, "run", killed_after_30)
    with pytest.raises(KeyboardInterrupt):
        stages.mvr_stage(config)(out, work)
    monkeypatch.setattr(MVRCollector, "run", run)
    meta = stages.mvr_stage(config)(out, work)
    assert meta["queries"] == meta["mvr_queries"] == meta_full["queries"] == 60
    a = torch.load(full / "model.pt", weights_only=True)
    b = torch.load(out / "model.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a if isinstance(a[k], torch.Tensor))


@pytest.mark.parametrize("kill_step", [160, 60])
def test_a_killed_and_resumed_sac_stage_logs_the_rows_of_an_uninterrupted_one(tmp_path, kill_step):
    """The CSV rows a killed attempt wrote survive (beside the checkpoint); those past the checkpoint
    are dropped on resume, so the artefact's logs equal an uninterrupted run's, row for row. Killed
    before its first checkpoint (step 60 < 100), the stage starts over, and so do its rows."""
    from torchrl_dr.envs import make_simulator
    from torchrl_dr.loggers import make_logger
    from torchrl_dr.pipeline.artefacts import ArtefactStore
    from torchrl_dr.pipeline.config.behavior import SACConfig

    class Killed(RuntimeError):
        pass

    sac = SACConfig(init_random_steps=40, frames_per_batch=20, batch_size=32, hidden=[16, 16], checkpoint_every=100,
                    num_envs=2)
    config = stages.SACStageConfig(sac=sac, steps=400, seed=0, progress=True)

    def factory():
        sim = make_simulator("pendulum")
        return SimulatorEnv(sim, seed=0), sim

    def logger_factory(out):
        return make_logger({"backend": "csv"}, "behavior_model", out / "logs", tmp_path)

    def kill_at(step):
        def log(line):
            if line.startswith("SAC ") and int(line.split()[1].split("/")[0]) >= step:
                raise Killed(line)
        return log

    def scalars(art):
        return {p.name: p.read_text() for p in sorted((art.path / "logs").glob("**/scalars/*.csv"))}

    ref = ArtefactStore(tmp_path / "ref", log=lambda _: None).run(
        "behavior_model", {"k": 1}, stages.sac_stage(factory, config, lambda _: None, logger_factory))
    store = ArtefactStore(tmp_path / "resumed", log=lambda _: None)
    with pytest.raises(Killed):  # killed at step kill_step of 400; the first checkpoint is at 100
        store.run("behavior_model", {"k": 1}, stages.sac_stage(factory, config, kill_at(kill_step), logger_factory))
    work = next((tmp_path / "resumed").glob("behavior_model-*.work"))
    assert (work / "sac_checkpoint.pt").is_file() == (kill_step > 100)
    rows = (work / "logs" / "train" / "scalars" / "loss_qvalue.csv").read_text().splitlines()
    assert rows and max(int(r.split(",")[0]) for r in rows) >= kill_step  # the killed attempt's rows
    art = store.run("behavior_model", {"k": 1}, stages.sac_stage(factory, config, lambda _: None, logger_factory))
    got, want = scalars(art), scalars(ref)
    assert set(got) == set(want) >= {"loss_qvalue.csv", "recent_return.csv"}
    assert got == want
