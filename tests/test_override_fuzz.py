"""Fuzzed command-line overrides: each is accepted, or refused on one line naming the key, before any work.

Override lists are drawn over every key of the config schema (the structured-config dataclasses of
:mod:`torchrl_dr.config`, walked field by field) plus unknown keys, with values of the wrong type,
out-of-range numbers, empty lists, and ``nan`` / ``inf`` strings. Each list goes through what
``python -m torchrl_dr.run`` does before any work: hydra's composition of the ``smoke``
experiment, then :func:`torchrl_dr.run.check_config` (``validate`` and a writable
``artefact_dir``); a failure must be one the CLI reports as a single line naming the key
(:func:`torchrl_dr.run.config_error_line`), never an uncaught exception (a traceback), and nothing
may be written in ``artefact_dir``. An accepted list must give a config that every stage's typed
config is built from (what the pipeline does first) and whose simulators and evaluation
perturbations build.

``FUZZ_OVERRIDES=<n>`` runs n examples instead of the suite's few hundred (a longer search);
``FUZZ_REPORT=<file>`` appends one JSON line per example (overrides, outcome, the CLI's line).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import typing
from pathlib import Path

from hydra import compose, initialize_config_dir
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from torchrl_dr.config import METHOD_LABELS, PLANNER_LABELS, Config, register_configs
from torchrl_dr.run import check_config, config_error_line

CONF = str(Path(__file__).resolve().parent.parent / "torchrl_dr" / "conf")
register_configs()
EXAMPLES = int(os.environ.get("FUZZ_OVERRIDES", "300"))
REPORT = os.environ.get("FUZZ_REPORT", "")


def schema_keys(cls: type = Config, prefix: str = "") -> dict[str, typing.Any]:
    """Every leaf key of the structured config and its annotated type (dict-valued fields are leaves)."""
    out: dict[str, typing.Any] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key, tp = f"{prefix}{f.name}", hints[f.name]
        if dataclasses.is_dataclass(tp):
            out.update(schema_keys(tp, f"{key}."))
        else:
            out[key] = tp
    return out


KEYS = schema_keys()
#: keys no schema has: a typo of a group, of a leaf, and one under a dataclass node
UNKNOWN = ["algo.nokey", "collector.budgett", "zzz", "behavior.sac.nope", "eval.perturbations.length.nope"]
#: values of every kind: wrong types, out-of-range numbers, empty containers, nan / inf strings
VALUES = ["abc", "''", "null", "true", "false", "0", "1", "-1", "2", "7", "0.5", "-0.5", "1.5", "1e9", "-1e9",
          "1e-12", "nan", "inf", "-inf", "'nan'", "[]", "[0]", "[1,2]", "['x']", "{}", "{a: 1}", "[nan]",
          "cpu", "cuda", "sac", "mpc", "tv", "kl", "model", "simulator", "l", "random_action"]


def _value_for(tp: typing.Any) -> st.SearchStrategy[str]:
    """Mostly values of any kind, sometimes ones of the right shape for the key's type (to go deeper)."""
    origin = typing.get_origin(tp)
    if tp is bool:
        typed = st.sampled_from(["true", "false"])
    elif tp is int:
        typed = st.sampled_from(["-1", "0", "1", "3", "100000"])
    elif tp is float:
        typed = st.sampled_from(["-1.0", "0.0", "1e-6", "0.5", "1.0", "2.0", "nan", "inf", "-inf"])
    elif origin in (list, typing.List):
        typed = st.sampled_from(["[]", "[0]", "[1,2]", "[-1]", "[nan]", "[inf]"])
    elif origin in (dict, typing.Dict):
        typed = st.sampled_from(["{}", "{l: 1.5}", "{lx: 1}", "{l: nan}", "{m: -1}"])
    else:
        typed = st.sampled_from(["''", "x", "none", "nan"])
    return st.one_of(typed, st.sampled_from(VALUES))


@st.composite
def override_lists(draw) -> list[str]:
    n = draw(st.integers(min_value=1, max_value=3))
    out = []
    for _ in range(n):
        if draw(st.integers(0, 9)) == 0:
            key = draw(st.sampled_from(UNKNOWN))
            prefix = draw(st.sampled_from(["", "+"]))
            out.append(f"{prefix}{key}={draw(st.sampled_from(VALUES))}")
            continue
        key = draw(st.sampled_from(sorted(k for k in KEYS if k != "artefact_dir")))
        out.append(f"{key}={draw(_value_for(KEYS[key]))}")
    return out


def _key_of(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _names_a_key(line: str, overrides: list[str]) -> bool:
    """The line names an overridden key, or (a rule across keys) a key of the same group."""
    for o in overrides:
        key = _key_of(o)
        if key in line or o.split("=", 1)[0] in line:
            return True
        group = key.split(".")[0]
        if f"{group}." in line or f"{group}=" in line:
            return True
    return False


def _stage_configs(cfg) -> None:
    """What the pipeline builds from the config before its first stage: every stage's typed config."""
    from torchrl_dr.config import perturbation_configs
    from torchrl_dr.eval.harness import Perturbation, evaluation_sims
    from torchrl_dr.pipeline import stages

    OmegaConf.to_object(cfg)
    sim = stages.build_simulator(OmegaConf.to_container(cfg.env, resolve=True))
    for name, p in perturbation_configs(cfg).items():
        evaluation_sims(sim, Perturbation(name=name, knob=p.knob, values=list(p["values"]), mode=p.mode,
                                          fixed=dict(p.fixed)))
    stages.MVRStageConfig.from_config(cfg)
    stages.SACStageConfig.from_config(cfg, cfg.behavior.sac.model_steps, 0)
    stages.DatasetStageConfig.from_config(cfg, 0.1, 0, 0)
    stages.EvaluationStageConfig.from_config(cfg)
    for name in METHOD_LABELS:
        stages.OfflineStageConfig.from_config(cfg, name, 0)
    for name in PLANNER_LABELS:
        stages.PlannerStageConfig.from_config(cfg, name, 0)


with initialize_config_dir(config_dir=CONF, version_base="1.3"):
    SMOKE = compose(config_name="config", overrides=["experiment=smoke"])


def _composed(overrides: list[str], full: bool = False):
    """The config hydra composes from ``experiment=smoke`` and ``overrides``.

    ``full``: hydra's whole composition (a third of a second); otherwise the composed smoke config
    with the overrides applied by the function hydra's composition applies them with (parsed by
    hydra's override parser, merged in struct mode), which raises the same errors (checked by
    :func:`test_fast_composition_matches_hydras`).
    """
    if full:
        with initialize_config_dir(config_dir=CONF, version_base="1.3"):
            return compose(config_name="config", overrides=["experiment=smoke", *overrides])
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.override_parser.overrides_parser import OverridesParser

    cfg = copy.deepcopy(SMOKE)
    ConfigLoaderImpl._apply_overrides_to_config(OverridesParser.create().parse_overrides(overrides), cfg)
    return cfg


def _outcome(overrides: list[str], artefacts: Path, full: bool = False) -> tuple[str, typing.Any]:
    """``("refused", the CLI's line)`` or ``("accepted", cfg)``; fails on an error the CLI would not
    report as a config error (a traceback)."""
    try:
        cfg = _composed([*overrides, f"artefact_dir={artefacts}"], full)
        check_config(cfg)
    except Exception as err:  # noqa: BLE001 - what the CLI would meet
        line = config_error_line(err)
        assert line is not None, f"{overrides}: not reported as a config error (a traceback): {type(err).__name__}: {err}"
        return "refused", line
    return "accepted", cfg


PROPERTY = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@PROPERTY
@given(override_lists())
def test_fuzzed_overrides_are_accepted_or_refused_on_one_line_naming_the_key(tmp_path_factory, overrides):
    artefacts = tmp_path_factory.mktemp("fuzz") / "artefacts"
    outcome, got = _outcome(overrides, artefacts)
    if REPORT:
        with open(REPORT, "a") as fh:
            fh.write(json.dumps({"overrides": overrides, "outcome": outcome,
                                 "line": got if outcome == "refused" else None}) + "\n")
    if outcome == "refused":
        assert "\n" not in got, (overrides, got)
        assert _names_a_key(got, overrides), (overrides, got)
        assert not artefacts.exists(), (overrides, "refused, but artefact_dir was created")
        return
    unknown = [o for o in overrides if _key_of(o) in UNKNOWN]
    assert not unknown, f"{overrides}: the unknown key(s) of {unknown} were accepted"
    assert not any(artefacts.iterdir()), (overrides, "accepted: nothing may be written before the run starts")
    _stage_configs(got)


@settings(max_examples=12, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(override_lists())
def test_fast_composition_matches_hydras(tmp_path_factory, overrides):
    """The shortcut the fuzz test composes with refuses and accepts what hydra's whole composition does."""
    artefacts = tmp_path_factory.mktemp("fuzz") / "artefacts"
    fast, got_fast = _outcome(overrides, artefacts)
    full, got_full = _outcome(overrides, artefacts, full=True)
    assert fast == full, (overrides, got_fast, got_full)
    if fast == "refused":
        assert got_fast == got_full
    else:
        assert OmegaConf.to_container(got_fast) == OmegaConf.to_container(got_full)


def test_schema_walk_lists_every_group():
    """The fuzzer draws keys of every config group, leaves of nested groups included."""
    groups = {k.split(".")[0] for k in KEYS}
    assert {"env", "model", "collector", "behavior", "algo", "eval", "logger", "seed", "device"} <= groups
    assert "behavior.sac.hidden" in KEYS and "algo.mvr_rfqi.rho" in KEYS and "algo.mvr_rfvi.actor_critic.hidden" in KEYS
