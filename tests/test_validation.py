"""Full validation before any work: bad configs exit at once, naming the key, and write no artefact.

Each bad override is applied to the ``smoke`` experiment and run through ``run_pipeline``: it must
raise ``ValueError`` naming the key (and its valid range) before the run directory or any
artefact exists. One goes through the hydra CLI in a subprocess (non-zero exit, nothing written).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_dr.config import register_configs
from torchrl_dr.pipeline.runner import run_pipeline

ROOT = Path(__file__).resolve().parent.parent
CONF = str(ROOT / "conf")
register_configs()

#: (override(s), text the error must contain: the key and what was expected)
BAD_CONFIGS = [
    (["algo.rfqi.rho=1.5"], r"algo.rfqi.rho=1.5 is out of range for divergence='tv': expected rho in (0, 1]"),
    (["algo.rfqi.rho=0"], "algo.rfqi.rho=0.0 is out of range for divergence='tv'"),
    (["algo.mvr_rfqi.rho=-0.1"], "algo.mvr_rfqi.rho=-0.1 is out of range for divergence='kl': expected rho in (0, inf]"),
    (["algo.mvr_rfqi.rho=inf"], "algo.mvr_rfqi.rho=inf is out of range"),
    (["algo.mvr_rfqi.rho=nan"], "algo.mvr_rfqi.rho=nan is out of range"),
    (["algo.rfqi.divergence=kl"], "algo.rfqi.divergence='kl' with algo.rfqi.k_samples=0 is not supported"),
    (["algo.rfqi.divergence=chi2"], "chi2 needs k_samples >= 1"),
    (["algo.mvr_rfqi.k_samples=0"], "algo.mvr_rfqi.divergence='kl' with algo.mvr_rfqi.k_samples=0"),
    (["algo.rfqi.k_samples=4"], "algo.rfqi.k_samples=4 needs data=model"),
    (["algo.fqi.epsilon=1.5"], "algo.fqi.epsilon=1.5 must lie in [0, 1]"),
    (["+eval.perturbations.mass={knob: massx, values: [0.1]}"],
     "eval.perturbations.mass.knob='massx' names unknown knob(s) ['massx'] for env.name='pendulum'"),
    (["eval.perturbations.length.knob='l,lx'"], "unknown knob(s) ['lx']"),
    (["+eval.perturbations.length.fixed={lx: 1.0}"], "eval.perturbations.length.fixed has unknown knob(s) ['lx']"),
    (["eval.perturbations.length.values=[]"], "eval.perturbations.length.values is empty"),
    (["eval.perturbations.length.values=[0.0,-1.0]"], "eval.perturbations.length (knob='l'"),
    (["eval.perturbations.random_action.values=[1.5]"], "must be probabilities in [0, 1]"),
    (["~eval.perturbations.length", "~eval.perturbations.random_action"], "eval.perturbations is empty"),
    (["+env.params.lx=1.0"], "env.params={'lx': 1.0}"),
    (["+env.params.m=-1.0"], "parameter 'm' must be > 0"),
    (["env.noise_std=-0.1"], "noise_std must be a finite number >= 0"),
    (["collector.budget=0"], "collector.budget=0 must be >= 1"),
    (["collector.pool_refresh_every=0"], "collector.pool_refresh_every=0 must be >= 1"),
    (["behavior.dataset.num_transitions=0"], "behavior.dataset.num_transitions=0 must be >= 1"),
    (["behavior.sac.model_steps=0"], "behavior.sac.model_steps=0 must be >= 1"),
    (["behavior.sac.hidden=[]"], "behavior.sac.hidden=[] must be a non-empty list"),
    (["behavior.sac.tau=0"], "behavior.sac.tau=0.0 must lie in (0, 1]"),
    (["algo.fqi.steps=0"], "algo.fqi.steps=0 must be >= 1"),
    (["algo.gamma=1.0"], "algo.gamma=1.0 must lie in (0, 1)"),
    (["algo.lr=0"], "algo.lr=0.0 must be a finite number > 0"),
    (["eval.episodes=0"], "eval.episodes=0 must be >= 1"),
    (["eval.methods=[MPC]"], "eval.methods=['MPC'] names ['MPC']; expected some of"),
    (["algo.rfqi.enabled=false", "eval.methods=[RFQI]", "eval.zero_action=false"], "leaves no method to evaluate"),
    # an RFQI-only keyword the pipeline does not set itself: the FQI losses refuse it
    (["+algo.loss_kwargs.per_sample_rho=false"],
     "algo.loss_kwargs={'per_sample_rho': False} is not accepted by the loss of algo.mvr_fqi"),
    (["+algo.loss_kwargs.lmbda=2.0"], "algo.loss_kwargs={'lmbda': 2.0} is not accepted"),
    (["behavior=mpc", "behavior.mpc.top_k=100"], "behavior.mpc.top_k=100 must lie in [1, behavior.mpc.num_candidates=30]"),
    (["model.hyperparameters=fit", "model.fit_points=0"], "model.fit_points=0 must be >= 1"),
    (["algo.mvr_rfvi.route=actor_critic", "algo.mvr_rfvi.actor_critic.gain_randomization=true"],
     "algo.mvr_rfvi.actor_critic.gain_randomization=true draws a gain of the gain set per episode; it needs "
     "robust=true and target='gain'"),
    (["algo.mvr_rfvi.route=actor_critic", "algo.mvr_rfvi.target=tv_s", "algo.mvr_rfvi.rho=0.2",
      "algo.mvr_rfvi.actor_critic.history=true"], "algo.mvr_rfvi.actor_critic.history=true is not supported with "
     "target='tv_s'"),
]


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=smoke", *overrides])


def _files(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*")) if path.exists() else []


@pytest.mark.parametrize("overrides, message", BAD_CONFIGS, ids=[" ".join(o) for o, _ in BAD_CONFIGS])
def test_bad_config_is_rejected_before_any_work(tmp_path, overrides, message):
    cfg = _compose([*overrides, f"artefact_dir={tmp_path / 'artefacts'}"])
    with pytest.raises(ValueError) as err:
        run_pipeline(cfg, tmp_path / "run", log=lambda msg: pytest.fail(f"work started: {msg}"))
    assert message in str(err.value)
    assert _files(tmp_path) == []  # no run directory, no artefact directory, nothing


def test_smoke_config_itself_is_accepted():
    from torchrl_dr.config import validate

    validate(_compose([]))


def test_bad_config_through_the_hydra_cli_exits_nonzero_and_writes_no_artefact(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "torchrl_dr.run", "experiment=smoke", "algo.rfqi.rho=1.5",
         f"hydra.run.dir={run_dir}", f"artefact_dir={tmp_path / 'artefacts'}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "algo.rfqi.rho=1.5 is out of range for divergence='tv': expected rho in (0, 1]" in proc.stderr + proc.stdout
    assert "[run ]" not in proc.stdout
    assert not (tmp_path / "artefacts").exists()
    # hydra's own bookkeeping (.hydra/, run.log) only: no config.yaml, timings or results of the pipeline
    assert {p.split("/")[0] for p in _files(run_dir)} <= {".hydra", "run.log"}
