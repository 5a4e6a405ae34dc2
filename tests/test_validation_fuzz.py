"""Property tests of the config validation: a random override is rejected up front or accepted by the stages.

Random overrides of the ``smoke`` experiment (valid and invalid values of the keys with range and
cross-key rules) either make :func:`torchrl_dr.config.validate` raise a ``ValueError`` that names
a key related to the override, or are accepted; then every stage constructor that checks its
arguments accepts them too (simulator, perturbation simulators, MVR collector, losses, offline
trainer, MPC planner), so nothing the config decides can fail later. The pipeline itself is not
run per example (the end-to-end runs are in test_pipeline.py and test_fault_injection.py).

The tables the validation keeps (rho range per divergence, single-sample divergences) are checked
against the loss code they mirror.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf, open_dict
from tensordict import TensorDict

from torchrl_dr.config import METHOD_LABELS, RHO_RANGES, SINGLE_SAMPLE_DIVERGENCES, register_configs, validate
from torchrl_dr.pipeline.stages import offline as _offline_stage  # noqa: F401  (adds the algo.loss_kwargs check to validate)

CONF = str(Path(__file__).resolve().parent.parent / "torchrl_dr" / "conf")
register_configs()
with initialize_config_dir(config_dir=CONF, version_base="1.3"):
    SMOKE = compose(config_name="config", overrides=["experiment=smoke"])

# derandomized: CI runs the same examples every time (a failure reproduces; no flaky landings)
PROPERTY = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
METHODS = list(METHOD_LABELS)
RHOS = st.sampled_from([-1.0, 0.0, 1e-3, 0.3, 1.0, 1.0 + 1e-9, 1.5, 50.0, math.nan, math.inf])
COUNTS = st.sampled_from([-1, 0, 1, 3, 7])

#: key -> strategy of values (a key with "{m}" is drawn for a random method)
OVERRIDES = {
    "algo.{m}.rho": RHOS,
    "algo.{m}.divergence": st.sampled_from(["tv", "kl", "chi2"]),
    "algo.{m}.k_samples": st.sampled_from([-1, 0, 1, 4]),
    "algo.{m}.data": st.sampled_from(["model", "simulator"]),
    "algo.{m}.robust": st.booleans(),
    "algo.{m}.enabled": st.booleans(),
    "algo.{m}.epsilon": st.sampled_from([-0.1, 0.0, 0.5, 1.0, 1.1]),
    "algo.{m}.steps": COUNTS,
    "algo.{m}.batch_size": COUNTS,
    "algo.gamma": st.sampled_from([-0.1, 0.0, 0.5, 0.99, 1.0]),
    "algo.tau": st.sampled_from([0.0, 0.005, 1.0, 1.5]),
    "algo.loss_kwargs": st.sampled_from([{}, {"lmbda": 0.5}, {"lmbda": 2.0}, {"tv_floor": "zero"},
                                         {"num_target_actions": 0}, {"num_target_actions": 4}, {"nonsense": 1}]),
    "collector.budget": COUNTS,
    "collector.num_candidates": COUNTS,
    "collector.queries_per_batch": COUNTS,
    "collector.pool_refresh_every": st.sampled_from([None, 0, 1, 5]),
    "collector.refine_top": st.sampled_from([-1, 0, 2]),
    "env.params": st.dictionaries(st.sampled_from(["l", "m", "g", "lx"]), st.sampled_from([-1.0, 0.0, 0.5, 2.0]),
                                  max_size=2),
    "env.noise_std": st.sampled_from([-0.1, 0.0, 0.01]),
    "eval.perturbations.length.knob": st.sampled_from(["l", "m", "g", "l,m", "l, g", "lx", "random_action", ""]),
    "eval.perturbations.length.values": st.lists(st.sampled_from([-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0]), max_size=3),
    "eval.perturbations.length.mode": st.sampled_from(["relative", "absolute"]),
    "eval.perturbations.length.fixed": st.dictionaries(st.sampled_from(["g", "m", "gx"]),
                                                       st.sampled_from([-1.0, 1.0, 9.8]), max_size=1),
    "eval.methods": st.lists(st.sampled_from(["MVR+RFQI", "MVR+FQI", "RFQI", "FQI", "SAC", "MPC", "XYZ"]),
                             max_size=2, unique=True),
    "eval.episodes": COUNTS,
    "behavior.kind": st.sampled_from(["sac", "mpc"]),
    "behavior.mpc.top_k": st.sampled_from([0, 1, 6, 30, 31]),
    "behavior.sac.model_steps": COUNTS,
    "behavior.sac.hidden": st.sampled_from([[], [8], [0, 8]]),
    "behavior.dataset.num_transitions": COUNTS,
}

#: an override of the key on the left may make a rule of the keys on the right fail
RELATED = {
    # stochastic data (env.noise_std > 0, sampled model data) rule out a method's closed-form TV target
    "env": ("env", "eval.perturbations", "algo."),
    "behavior.dataset.model_mode": ("behavior.dataset", "algo."),
    "eval.perturbations": ("eval.perturbations",),
    "eval.methods": ("eval.methods",),
    "behavior.kind": ("behavior.mpc", "eval.methods"),
    "algo.loss_kwargs": ("algo.loss_kwargs",),
}


@st.composite
def overrides(draw):
    keys = draw(st.lists(st.sampled_from(sorted(OVERRIDES)), min_size=1, max_size=4, unique=True))
    out = {}
    for key in keys:
        concrete = key.replace("{m}", draw(st.sampled_from(METHODS)))
        out[concrete] = draw(OVERRIDES[key])
    return out


def _apply(over: dict):
    cfg = copy.deepcopy(SMOKE)
    with open_dict(cfg):  # as hydra's "+key=value" (e.g. a perturbation's fixed knobs)
        for key, value in over.items():
            OmegaConf.update(cfg, key, value, merge=False)
    return cfg


def _related_prefixes(key: str) -> tuple[str, ...]:
    for stem, related in RELATED.items():
        if key.startswith(stem):
            return related
    parts = key.split(".")
    if parts[0] == "algo" and parts[1] in METHOD_LABELS:
        # disabling a method can leave eval.methods with nothing to evaluate; a changed method
        # can make algo.loss_kwargs unacceptable for its loss
        return (f"algo.{parts[1]}", "eval.methods", "algo.loss_kwargs")
    return (".".join(parts[:2]),)


def _stages_accept(cfg) -> None:
    """Builds every stage object whose constructor checks what the config decides (no query, no training)."""
    from torchrl_dr.envs import PlanningSimulatorEnv
    from torchrl_dr.modules import EpsilonGreedy
    from torchrl_dr.collectors import MVRCollector
    from torchrl_dr.config import perturbation_configs
    from torchrl_dr.eval.harness import Perturbation, evaluation_sims
    from torchrl_dr.models import GPDynamicsModel
    from torchrl_dr.pipeline import stages
    from torchrl_dr.pipeline.stages.offline import build_loss
    from torchrl_dr.trainers import OfflineTrainer
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    plain = OmegaConf.to_container(cfg, resolve=True)
    sim = stages.build_simulator(plain["env"])
    for name, p in perturbation_configs(cfg).items():
        evaluation_sims(sim, Perturbation(name=name, knob=p.knob, values=list(p["values"]), mode=p.mode,
                                          fixed=dict(p.fixed)))
    col = plain["collector"]
    MVRCollector(sim, GPDynamicsModel.from_simulator(sim, hyperparams=sim.name), col["budget"],
                 strategy=col["strategy"], queries_per_batch=col["queries_per_batch"],
                 num_candidates=col["num_candidates"], pool_refresh_every=col["pool_refresh_every"],
                 refine_top=col["refine_top"], refine_steps=col["refine_steps"], progress=False)
    if plain["behavior"]["kind"] == "mpc":
        stages.make_mpc_policy(PlanningSimulatorEnv(sim, seed=0), plain["behavior"]["mpc"])
    n = 4
    data = TensorDict({
        "observation": torch.zeros(n, sim.state_dim), "action": torch.zeros(n, sim.action_dim),
        ("next", "observation"): torch.zeros(n, sim.state_dim), ("next", "reward"): torch.zeros(n, 1),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool)}, [n])
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(n))
    rb.extend(data)
    algo = {k: v for k, v in plain["algo"].items() if k not in METHOD_LABELS}
    for key in METHOD_LABELS:
        m = plain["algo"][key]
        if not m["enabled"]:
            continue
        low, high = sim.action_bounds
        EpsilonGreedy(lambda td: td, low, high, m["epsilon"], torch.Generator().manual_seed(0))
        loss = build_loss(m, algo, plain["env"], 0)
        OfflineTrainer(loss, rb, total_updates=m["steps"], batch_size=m["batch_size"], lr=algo["lr"], tau=algo["tau"],
                       log_every=algo["log_every"], checkpoint_every=0, progress_bar=False)


@PROPERTY
@given(overrides())
def test_random_override_is_rejected_up_front_or_accepted_by_every_stage(over):
    cfg = _apply(over)
    try:
        validate(cfg)
    except ValueError as err:
        msg = str(err)
        named = re.match(r"^([a-z_]+(?:\.[A-Za-z0-9_+]+)+)", msg)
        assert named, f"the message does not start with the key it rejects: {msg}"
        related = {p for key in over for p in _related_prefixes(key)}
        assert any(named.group(1).startswith(p) for p in related), (over, msg)
        return
    _stages_accept(cfg)


@PROPERTY
@given(st.sampled_from(["tv", "kl", "chi2"]), RHOS, st.sampled_from(["single", "k_samples"]))
def test_validation_tables_mirror_the_robust_loss(divergence, rho, sample_mode):
    """RHO_RANGES and SINGLE_SAMPLE_DIVERGENCES accept exactly what RFQILoss accepts."""
    from torchrl_dr.objectives import RFQILoss

    low, high = RHO_RANGES[divergence]
    expected = math.isfinite(rho) and low < rho <= high
    expected = expected and (sample_mode == "k_samples" or divergence in SINGLE_SAMPLE_DIVERGENCES)
    try:
        RFQILoss(3, 1, divergence=divergence, rho=rho, sample_mode=sample_mode, action_bounds=([-2.0], [2.0]),
                 reward_bounds=(-1.0, 0.0))
        accepted = True
    except ValueError:
        accepted = False
    assert accepted == expected, (divergence, rho, sample_mode)

