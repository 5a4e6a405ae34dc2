"""The ``device`` setting: rejected up front when unavailable, absent from CPU artefact keys, honoured on CUDA.

On a CPU-only machine ``device=cuda`` must fail in ``validate`` (before any directory or
artefact exists) with a message naming the key and the value; ``device=cpu`` must leave every
artefact key as it was before the setting existed. The CUDA run (skipped without a GPU) trains
and evaluates a reduced smoke pipeline with ``device=cuda``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_dr.config import register_configs, validate, validate_device
from torchrl_dr.envs import SimulatorEnv
from torchrl_dr.modules import OnDevice, on_device
from torchrl_dr.pipeline import stages
from torchrl_dr.pipeline.runner import run_pipeline

ROOT = Path(__file__).resolve().parent.parent
CONF = str(ROOT / "torchrl_dr" / "conf")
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
    """MVR (CPU), SAC on the model and on P^o, both datasets, FQI / RFQI (the state-sample floor's
    buffers follow the loss) and their MVR forms, evaluation, on CUDA."""
    methods = "eval.methods=[FQI,RFQI,MVR+FQI,MVR+RFQI,SAC,zero-action]"
    cpu = run_pipeline(_compose([methods, f"artefact_dir={tmp_path / 'cpu'}"]), tmp_path / "cpu_run", log=lambda m: None)
    gpu = run_pipeline(_compose([methods, "device=cuda", f"artefact_dir={tmp_path / 'gpu'}"]), tmp_path / "gpu_run",
                       log=lambda m: None)
    with open(gpu["results"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["method"] for r in rows} == {"FQI", "MVR+FQI", "SAC", "zero-action"}
    assert all(math.isfinite(float(r["return"])) for r in rows)
    names = lambda root: {p.name.split("-")[0]: p.name for p in root.iterdir() if p.is_dir()}  # noqa: E731
    on_cpu, on_gpu = names(tmp_path / "cpu"), names(tmp_path / "gpu")
    assert on_cpu["mvr"] == on_gpu["mvr"]  # MVR runs on the CPU: the same key
    for stage in ("behavior_model", "baseline_true", "offline_fqi", "offline_mvr_fqi", "evaluation"):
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
