"""End-to-end pipeline: the `smoke` experiment in a subprocess, resume, fail-fast, query counts,
determinism; and the CEM-MPC (Cartpole) branch in-process at tiny budgets."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_dr.config import Config
from torchrl_dr.eval.harness import RESULT_COLUMNS
from torchrl_dr.data import generate_dataset, load_dataset
from torchrl_dr.pipeline.runner import as_config, run_pipeline

ROOT = Path(__file__).resolve().parent.parent


def _run(args: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    return subprocess.run([sys.executable, "-m", "torchrl_dr.run", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("smoke") / "run"
    first = _run(["experiment=smoke", f"hydra.run.dir={run_dir}"])
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    return run_dir, first


def test_smoke_writes_results_plots_and_table(smoke):
    run_dir, proc = smoke
    rows = _rows(run_dir / "results.csv")
    assert list(rows[0].keys()) == list(RESULT_COLUMNS)
    methods = {r["method"] for r in rows}
    assert methods == {"MVR+RFVI", "MVR+FVI", "MVR+RFQI", "MVR+FQI", "SAC", "RFQI", "FQI", "zero-action"}
    # every method x (2 length values + 1 random-action value) x 2 episodes
    assert len(rows) == 8 * 3 * 2
    assert {r["perturbation"] for r in rows} == {"length", "random_action"}
    for name in ("plot_pendulum_length.png", "plot_pendulum_random_action.png", "report.md", "timings.json"):
        assert (run_dir / name).stat().st_size > 0
    assert "Table 2" in proc.stdout and "| pendulum |" in proc.stdout
    timings = json.loads((run_dir / "timings.json").read_text())
    stages = [e["stage"] for e in timings["stages"]]
    assert stages[:3] == ["mvr", "behavior_model", "baseline_true"]
    assert {"dataset_model", "dataset_simulator", "offline_mvr_rfqi", "planner_mvr_rfvi", "planner_mvr_fvi",
            "evaluation"} <= set(stages)
    assert all(e["wall_s"] >= 0 and e["peak_rss_mb"] > 0 for e in timings["stages"])


def test_query_counts_in_csv_equal_the_simulator_counters(smoke):
    run_dir, _ = smoke
    rows = _rows(run_dir / "results.csv")
    queries = {}
    for r in rows:
        queries.setdefault(r["method"], set()).add(int(r["queries"]))
    metas = {}
    for d in (run_dir / "artefacts").iterdir():
        if d.is_dir() and (d / "meta.json").exists():
            metas[d.name.rsplit("-", 1)[0]] = json.loads((d / "meta.json").read_text())
    # counters recorded by the stages (sim.num_queries), and the budgets they must equal
    assert metas["mvr"]["queries"] == 20  # collector.budget
    assert metas["baseline_true"]["queries"] == 100  # behavior.sac.true_steps
    assert metas["behavior_model"]["queries"] == 0  # SAC on the learned model never queries P^o
    assert metas["dataset_model"]["queries"] == 0
    assert metas["dataset_simulator"]["queries"] == 2000  # behavior.dataset.num_transitions
    assert queries["MVR+RFQI"] == queries["MVR+FQI"] == {metas["mvr"]["queries"]}
    # the planners query only the learned model: their methods cost exactly MVR's queries
    assert metas["planner_mvr_rfvi"]["queries"] == metas["planner_mvr_fvi"]["queries"] == 0
    assert queries["MVR+RFVI"] == queries["MVR+FVI"] == {metas["mvr"]["queries"]}
    assert queries["zero-action"] == {0}
    assert queries["SAC"] == {metas["baseline_true"]["queries"]}
    total = metas["baseline_true"]["queries"] + metas["dataset_simulator"]["queries"]
    assert queries["RFQI"] == queries["FQI"] == {total}


def test_rerun_skips_finished_stages_and_reproduces_results(smoke):
    run_dir, _ = smoke
    before = (run_dir / "results.csv").read_bytes()
    again = _run(["experiment=smoke", f"hydra.run.dir={run_dir}"])
    assert again.returncode == 0, again.stderr[-3000:]
    assert "[run ]" not in again.stdout
    assert again.stdout.count("[skip]") >= 10
    assert (run_dir / "results.csv").read_bytes() == before


def test_changed_setting_reruns_only_dependent_stages(smoke, tmp_path):
    run_dir, _ = smoke
    # share the artefacts of the first run; change only the FQI step count
    proc = _run(["experiment=smoke", f"hydra.run.dir={tmp_path / 'run'}", f"artefact_dir={run_dir / 'artefacts'}",
                 "algo.fqi.steps=21"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    ran = [line.split()[2] for line in proc.stdout.splitlines() if line.startswith("[run ]")]
    assert ran == ["offline_fqi", "evaluation"]


def test_protocol_switch_reruns_only_the_evaluation(smoke, tmp_path):
    """Evaluating a finished run under another protocol reuses every training artefact."""
    run_dir, _ = smoke
    proc = _run(["experiment=smoke", f"hydra.run.dir={tmp_path / 'run'}", f"artefact_dir={run_dir / 'artefacts'}",
                 "eval.protocol=released_code",
                 "+eval.start={theta: {uniform: [-0.05, 0.05]}, theta_dot: {uniform: [-0.05, 0.05]}}"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    ran = [line.split()[2] for line in proc.stdout.splitlines() if line.startswith("[run ]")]
    assert ran == ["evaluation"]
    assert proc.stdout.count("[skip]") >= 10
    rows = _rows(tmp_path / "run" / "results.csv")
    assert {r["protocol"] for r in rows} == {"released_code"}
    assert {r["protocol"] for r in _rows(run_dir / "results.csv")} == {"paper_text"}
    assert (tmp_path / "run" / "report.md").stat().st_size > 0


def test_cost_benchmark_prints_one_json_object_with_every_method(smoke):
    run_dir, _ = smoke
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_pipeline.py"), "--from-run", str(run_dir)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)  # exactly one JSON object: json.loads refuses trailing text
    methods = {r["method"] for r in _rows(run_dir / "results.csv")}
    assert set(out["methods"]) == methods
    stage_cpu = {name: e["cpu_s"] for name, e in out["stages"].items()}
    rfqi = out["methods"]["MVR+RFQI"]
    assert rfqi["stages"] == ["behavior_model", "dataset_model", "mvr", "offline_mvr_rfqi"]
    assert rfqi["true_queries"] == 20 and out["methods"]["SAC"]["true_queries"] == 100
    assert rfqi["cpu_s"] >= stage_cpu["offline_mvr_rfqi"] > 0 and not rfqi["lower_bound"]
    assert out["methods"]["zero-action"]["stages"] == [] and out["methods"]["zero-action"]["cpu_s"] == 0


@pytest.mark.skipif(shutil.which("cc") is None, reason="model.mean_kernel=native needs a C compiler (cc)")
def test_native_mean_kernel_reruns_the_model_side_only(smoke, tmp_path):
    """``model.mean_kernel=native`` (float64 rounding apart, the same f_hat) gets its own keys for every
    stage on the learned model; the simulator side (SAC on P°, its dataset, RFQI, FQI) is reused."""
    run_dir, _ = smoke
    arts = tmp_path / "artefacts"  # a copy: the smoke run's own store keeps one artefact per model-side stage
    shutil.copytree(run_dir / "artefacts", arts)
    proc = _run(["experiment=smoke", f"hydra.run.dir={tmp_path / 'run'}", f"artefact_dir={arts}",
                 "model.mean_kernel=native"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    ran = {line.split()[2] for line in proc.stdout.splitlines() if line.startswith("[run ]")}
    skipped = {line.split()[1] for line in proc.stdout.splitlines() if line.startswith("[skip]")}
    assert {"mvr", "behavior_model", "dataset_model", "offline_mvr_rfqi", "offline_mvr_fqi", "planner_mvr_rfvi",
            "planner_mvr_fvi", "evaluation"} <= ran
    assert {"baseline_true", "dataset_simulator", "offline_rfqi", "offline_fqi"} <= skipped
    assert not ({"baseline_true", "dataset_simulator", "offline_rfqi", "offline_fqi"} & ran)


def test_model_horizon_trains_mvr_fqi_through_the_model_env(smoke, tmp_path):
    run_dir, _ = smoke
    proc = _run(["experiment=smoke", f"hydra.run.dir={tmp_path / 'run'}", f"artefact_dir={run_dir / 'artefacts'}",
                 "algo.mvr_fqi.model_horizon=3", "algo.mvr_fqi.tag=horizon-3"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    ran = [line.split()[2] for line in proc.stdout.splitlines() if line.startswith("[run ]")]
    assert ran == ["offline_mvr_fqi", "evaluation"]
    (art,) = [p for p in (run_dir / "artefacts").glob("offline_mvr_fqi-*")
              if json.loads((p / "method.json").read_text())["method"].get("model_horizon") == 3]
    assert {r["method"] for r in _rows(tmp_path / "run" / "results.csv")} >= {"MVR+FQI [horizon-3]"}


def test_same_seed_same_results_csv(smoke, tmp_path):
    """A fresh run reproduces results.csv; it logs to TensorBoard, which changes no number."""
    run_dir, _ = smoke
    pytest.importorskip("tensorboard")
    proc = _run(["experiment=smoke", f"hydra.run.dir={tmp_path / 'fresh'}", "logger=tensorboard"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[skip]" not in proc.stdout
    assert (tmp_path / "fresh" / "results.csv").read_bytes() == (run_dir / "results.csv").read_bytes()
    logs = tmp_path / "fresh" / "logs"
    for stage in ("behavior_model", "baseline_true", "offline_mvr_rfqi", "offline_mvr_fqi", "offline_rfqi",
                  "offline_fqi"):
        events = list((logs / stage).rglob("events.out.tfevents.*"))
        assert events and events[0].stat().st_size > 0, stage
    # the default csv logger keeps the trainers' CSVs inside the artefacts (smoke's offline stages
    # run fewer updates than log_every; SAC logs every update block)
    assert list((run_dir / "artefacts").glob("behavior_model-*/logs/train/scalars/loss_qvalue.csv"))
    assert list((run_dir / "artefacts").glob("offline_fqi-*/logs/train/scalars"))


@pytest.mark.parametrize(
    "override, message",
    [("algo.mvr_rfqi.rhoo=0.3", "rhoo"), ("collector.budget=many", "budget"), ("env.name=acrobot", "env.name"),
     ("model.mean_kernel=fused", "model.mean_kernel")],
)
def test_bad_override_fails_before_any_work(tmp_path, override, message):
    proc = _run(["experiment=smoke", f"hydra.run.dir={tmp_path / 'run'}", override], timeout=60)
    assert proc.returncode != 0
    assert message in proc.stderr + proc.stdout
    assert not (tmp_path / "run" / "artefacts").exists()
    assert "[run ]" not in proc.stdout


def test_dataset_is_memory_mapped_and_round_trips(tmp_path):
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from torchrl_dr.envs import make_simulator
    from torchrl_dr.envs.torchrl_env import SimulatorEnv

    sim = make_simulator("pendulum")
    env = SimulatorEnv(sim, seed=0)
    zero = TensorDictModule(lambda obs: torch.zeros(obs.shape[0], 1), in_keys=["observation"], out_keys=["action"])
    info = generate_dataset(env, zero, 250, tmp_path, num_envs=100)
    assert info["transitions"] == 250 and sim.num_queries == 300  # 3 batched steps of 100
    rb = load_dataset(tmp_path, batch_size=8)
    data = rb.storage._storage
    assert len(rb) == 250 and data["observation"].filename.startswith(str(tmp_path))
    # stored transitions are the simulator's: s' = f(s, a), r = r(s, a, s')
    obs, act, nxt = data["observation"][:], data["action"][:], data["next", "observation"][:]
    torch.testing.assert_close(make_simulator("pendulum").query(obs, act), nxt)
    torch.testing.assert_close(sim.reward(obs, act, nxt), data["next", "reward"][:, 0])
    assert isinstance(rb.sample(), TensorDict)
    with pytest.raises(ValueError, match="holds no dataset"):
        load_dataset(tmp_path / "nothing")


def test_mpc_pipeline_on_cartpole_tiny(tmp_path):
    """The CEM-MPC branch: MPC on the learned model as behaviour policy, MPC on P^o as baseline."""
    cfg = Config()
    cfg.name, cfg.progress = "mpc_tiny", False
    cfg.env.name = "cartpole"
    cfg.collector.budget, cfg.collector.num_candidates = 15, 100
    cfg.behavior.kind = "mpc"
    cfg.behavior.mpc.num_candidates, cfg.behavior.mpc.planning_horizon = 6, 3
    cfg.behavior.mpc.top_k, cfg.behavior.mpc.optim_steps = 2, 2
    cfg.behavior.dataset.num_transitions, cfg.behavior.dataset.num_envs = 200, 50
    for name in ("mvr_rfqi", "mvr_fqi", "rfqi", "fqi"):
        m = getattr(cfg.algo, name)
        m.steps, m.batch_size, m.epsilon = 5, 16, 0.3
    cfg.algo.fqi.enabled = False
    cfg.algo.mvr_fqi.enabled = False
    cfg.algo.mvr_fvi.enabled = False
    # the planner's CEM route on the 4-D Cartpole state, tiny
    rfvi = cfg.algo.mvr_rfvi
    rfvi.grid_points, rfvi.iterations, rfvi.states_per_iteration = [3], 2, 16
    rfvi.num_samples, rfvi.num_actions, rfvi.route = 2, 3, "cem"
    rfvi.cem.horizon, rfvi.cem.num_candidates, rfvi.cem.top_k, rfvi.cem.iterations = 3, 6, 2, 2
    cfg.eval.episodes = 2
    cfg = as_config(cfg)
    cfg.eval.perturbations = {"force_mag": {"knob": "force_mag", "values": [0.0]}}
    out = run_pipeline(cfg, tmp_path, log=lambda _: None)
    rows = _rows(Path(out["results"]))
    by_method = {}
    for r in rows:
        by_method.setdefault(r["method"], set()).add((int(r["queries"]), float(r["queries_per_step"])))
    per_step = 6 * 2 * 3
    assert by_method["MVR+RFQI"] == by_method["MVR+RFVI"] == {(15, 0.0)}
    assert by_method["zero-action"] == {(0, 0.0)}
    assert by_method["MPC"] == {(25 * per_step, per_step)}
    # RFQI: 200 data transitions on P^o, each step planned by MPC on P^o (4 steps x 50 envs)
    assert by_method["RFQI"] == {(200 + 4 * 50 * per_step, 0.0)}


def test_make_model_env_projects_onto_the_state_box_by_default():
    from torchrl_dr.envs import make_simulator
    from torchrl_dr.models import GPDynamicsModel
    from torchrl_dr.pipeline.stages import make_model_env, projected_fraction

    sim = make_simulator("pendulum")
    model = GPDynamicsModel.from_simulator(sim, hyperparams="pendulum")
    from torchrl_dr.collectors import MVRCollector

    MVRCollector(sim, model, 5, num_candidates=50, seed=0, progress=False).run()
    assert make_model_env(model, sim, "mean", seed=0).project_to_state_box
    raw = make_model_env(model, sim, "mean", seed=0, project_to_state_box=False)
    assert not raw.project_to_state_box and projected_fraction(raw) is None


@pytest.mark.parametrize(
    "script, args",
    [("mvr_rfqi_pendulum.py", ["--tiny"]), ("evaluate_any_policy.py", ["--episodes", "2"])],
)
def test_examples_run(tmp_path, script, args):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / script), *args, "--out", str(tmp_path)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert (tmp_path / "results.csv").exists() and (tmp_path / "report.md").exists()
    assert "Table 2" in proc.stdout


def test_offline_policy_decodes_eval_policy_samples_candidates(smoke):
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from torchrl_dr.pipeline.stages.offline import load_offline_policy

    run_dir, _ = smoke
    env_cfg = OmegaConf.to_container(OmegaConf.load(run_dir / "config.yaml").env, resolve=True)
    (art,) = [p for p in (run_dir / "artefacts").glob("offline_mvr_rfqi-*") if "." not in p.name]
    obs = TensorDict({"observation": torch.tensor([[3.0, 0.5], [0.1, -2.0]])}, [2])
    few, many = load_offline_policy(art, env_cfg, 1), load_offline_policy(art, env_cfg, 100)
    assert few.module.num_samples == 1 and many.module.num_samples == 100
    a1, a100 = few(obs.clone())["action"], many(obs.clone())["action"]
    assert a1.shape == a100.shape == (2, 1)
    # the same policy with the same seed is deterministic
    torch.testing.assert_close(load_offline_policy(art, env_cfg, 100)(obs.clone())["action"], a100)


def test_status_of_a_finished_smoke_run_is_done_for_every_stage(smoke):
    """`run_status` reads the store a real run wrote: every planned stage is done, with its cost."""
    from omegaconf import OmegaConf

    from torchrl_dr.pipeline.status import run_status

    run_dir, _ = smoke
    statuses = run_status(OmegaConf.load(run_dir / "config.yaml"), run_dir)  # untyped: read as the schema
    assert [s.state for s in statuses] == ["done"] * len(statuses) and len(statuses) == 11
    assert all((run_dir / "artefacts" / s.artefact / "meta.json").is_file() for s in statuses)
    assert all(s.spent_s > 0 for s in statuses if not s.name.startswith("dataset"))
    sac = next(s for s in statuses if s.name == "behavior_model")
    assert sac.unit == "steps" and sac.step == sac.total > 0
