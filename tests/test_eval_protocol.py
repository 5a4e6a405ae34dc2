"""Evaluation protocols: explicit start distributions, an evaluation nominal, the released presets.

The authors' released code evaluates other episodes than the paper's text: Pendulum from upright,
Cartpole near upright around l = 0.5, g = 9.8, Reacher with one stiff joint at a time. These tests
check the start distributions (parsing, checks before any work, sampling, both harnesses), the
``protocol`` column, and that each ``eval=<system>_released`` preset builds the released models.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_dr.config import eval_key, eval_protocol, perturbation_configs, register_configs, validate
from torchrl_dr.envs import SimulatorEnv, StartDistribution, make_simulator
from torchrl_dr.eval.harness import (PAPER_TEXT, EvalMethod, EvalProtocol, EnvSweep, Perturbation, evaluate,
                                     evaluate_env_sweeps, evaluation_sims, read_results, write_results)
from torchrl_dr.pipeline.runner import run_pipeline
from torchrl_dr.pipeline.stages import build_simulator

ROOT = Path(__file__).resolve().parent.parent
CONF = str(ROOT / "conf")
register_configs()

UPRIGHT = {"theta": {"uniform": [-0.05, 0.05]}, "theta_dot": {"uniform": [-0.05, 0.05]}}


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        return compose(config_name="config", overrides=overrides)


class _FirstStates:
    """A zero-torque policy that records the states of each call (the first call: s_0)."""

    def __init__(self) -> None:
        self.seen: list[torch.Tensor] = []

    def __call__(self, td):
        self.seen.append(td["observation"].clone())
        td.set("action", torch.zeros(*td["observation"].shape[:-1], 1, dtype=td["observation"].dtype))
        return td


# ------------------------------------------------------------------ the distribution itself
def test_start_distribution_samples_each_coordinate_from_its_law():
    sim = make_simulator("cartpole", start={"x": {"normal": [0.0, 0.02]}, "x_dot": {"normal": [0.5, 0.0]},
                                            "theta": {"uniform": [-0.2, 0.2]}, "theta_dot": {"uniform": [0.0, 0.05]}})
    s = sim.sample_initial_state(20000, generator=torch.Generator().manual_seed(0)).double()
    assert s.shape == (20000, 4)
    assert abs(s[:, 0].mean()) < 1e-3 and abs(s[:, 0].std() - 0.02) < 1e-3
    assert torch.all(s[:, 1] == 0.5)  # std 0: the mean exactly
    assert s[:, 2].min() >= -0.2 and s[:, 2].max() <= 0.2 and abs(s[:, 2].std() - 0.4 / math.sqrt(12)) < 3e-3
    assert s[:, 3].min() >= 0.0 and s[:, 3].max() <= 0.05


def test_start_travels_with_perturbed_simulators_and_is_reproducible():
    sim = make_simulator("pendulum", start=UPRIGHT)
    other = sim.with_params(l=2.0)
    assert other.start == sim.start and other.params["l"] == 2.0
    a = sim.sample_initial_state(5, generator=torch.Generator().manual_seed(3))
    b = other.sample_initial_state(5, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    # None restores the system's own start distribution (theta over the whole circle)
    own = sim.with_start(None).sample_initial_state(2000, generator=torch.Generator().manual_seed(0))
    assert own[:, 0].abs().max() > 3.0


def test_reacher_start_recomputes_the_derived_fingertip_coordinates():
    free = {n: {"uniform": [-0.1, 0.1]} for n in ("theta0", "theta1", "target_x", "target_y", "omega0", "omega1")}
    sim = make_simulator("reacher", start=free)
    s = sim.sample_initial_state(16, generator=torch.Generator().manual_seed(0)).double()
    assert s[:, :6].abs().max() <= 0.1
    # fingertip - target agrees with the kinematics the simulator steps with
    assert torch.allclose(sim.complete_state(s), s, atol=1e-6)
    own = make_simulator("reacher")
    x = own.sample_initial_state(8, generator=torch.Generator().manual_seed(1)).double()
    assert torch.allclose(own.complete_state(x), x, atol=1e-6)


@pytest.mark.parametrize("spec, message", [
    ({"theta": {"uniform": [-4.0, 0.0]}, "theta_dot": {"uniform": [0.0, 0.1]}},
     "start.theta: uniform [-4.0, 0.0] leaves the state box"),
    ({"theta": {"normal": [5.0, 0.1]}, "theta_dot": {"uniform": [0.0, 0.1]}}, "start.theta: normal mean 5.0 leaves"),
    ({"theta": {"uniform": [0.1, -0.1]}, "theta_dot": {"uniform": [0.0, 0.1]}}, "start.theta: uniform start"),
    ({"theta": {"normal": [0.0, -1.0]}, "theta_dot": {"uniform": [0.0, 0.1]}}, "std -1.0 < 0"),
    ({"theta": {"beta": [0.0, 1.0]}, "theta_dot": {"uniform": [0.0, 0.1]}}, "start.theta: unknown distribution 'beta'"),
    ({"theta": [0.0, 1.0], "theta_dot": {"uniform": [0.0, 0.1]}}, "start.theta=[0.0, 1.0]: expected one of"),
    ({"theta": {"uniform": [0.0]}, "theta_dot": {"uniform": [0.0, 0.1]}}, "start.theta.uniform=[0.0]: expected two"),
    ({"theta": {"uniform": ["a", 1]}, "theta_dot": {"uniform": [0.0, 0.1]}}, "expected two numbers"),
    ({"theta": {"uniform": [0.0, float("nan")]}, "theta_dot": {"uniform": [0.0, 0.1]}}, "must be finite"),
    ({"angle": {"uniform": [0.0, 0.1]}, "theta": {"uniform": [0.0, 0.1]}, "theta_dot": {"uniform": [0.0, 0.1]}},
     "start.angle: unknown coordinate for 'pendulum'; its state coordinates are ['theta', 'theta_dot']"),
    ({"theta": {"uniform": [0.0, 0.1]}}, "no distribution for coordinate(s) ['theta_dot']"),
    ({}, "names at least one coordinate"),
])
def test_bad_start_distribution_is_refused_naming_the_coordinate(spec, message):
    with pytest.raises(ValueError) as err:
        make_simulator("pendulum", start=spec)
    assert message in str(err.value)


def test_a_derived_coordinate_cannot_be_given():
    with pytest.raises(ValueError, match="tip_minus_target_x: a derived coordinate"):
        make_simulator("reacher").with_start({"tip_minus_target_x": {"uniform": [0.0, 0.1]}})


def test_start_distribution_round_trips_its_mapping():
    start = StartDistribution.from_mapping(UPRIGHT)
    assert StartDistribution.from_mapping(start.as_mapping()) == start


# ------------------------------------------------------------------ protocols and the harnesses
def test_protocol_paper_text_refuses_a_start_or_nominal():
    with pytest.raises(ValueError, match="paper_text"):
        EvalProtocol(start=UPRIGHT)
    with pytest.raises(ValueError, match="paper_text"):
        EvalProtocol(nominal={"l": 0.5})
    with pytest.raises(ValueError, match="protocol name"):
        EvalProtocol(name="released code")


def test_released_start_puts_the_first_pendulum_states_in_the_box_and_the_column_names_it(tmp_path):
    protocol = EvalProtocol("released_code", start=UPRIGHT)
    sim = protocol.simulator(make_simulator("pendulum"))
    policy = _FirstStates()
    rows = evaluate(sim, [EvalMethod("zero", policy)], [Perturbation("length_released", "l", [0.0, 1.0])],
                    episodes=16, seed=0, protocol=protocol.name)
    first = [policy.seen[0], policy.seen[200]]  # the first step of each point's episodes
    for s0 in first:
        assert s0.shape == (16, 2) and s0.abs().max() <= 0.05
    assert {r["protocol"] for r in rows} == {"released_code"}
    write_results(rows, tmp_path / "results.csv")
    assert {r["protocol"] for r in read_results(tmp_path / "results.csv")} == {"released_code"}


def test_results_written_before_the_protocol_column_read_as_paper_text(tmp_path):
    rows = evaluate(make_simulator("pendulum"), [EvalMethod("zero", _FirstStates())],
                    [Perturbation("length", "l", [0.0])], episodes=2)
    assert {r["protocol"] for r in rows} == {PAPER_TEXT}
    path = write_results(rows, tmp_path / "results.csv")
    lines = path.read_text().splitlines()
    path.write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")  # drop the last column
    assert "protocol" not in path.read_text().splitlines()[0]
    assert {r["protocol"] for r in read_results(path)} == {PAPER_TEXT}


def test_torchrl_env_harness_starts_where_the_simulator_says():
    sim = make_simulator("pendulum", start=UPRIGHT)
    seen = []

    def policy(td):
        seen.append(td["observation"].clone())
        td.set("action", torch.zeros(*td["observation"].shape[:-1], 1))
        return td

    sweep = EnvSweep("length_released", lambda l: SimulatorEnv(sim.with_params(l=l), batch_size=[4]), [1.0])
    rows = evaluate_env_sweeps("pendulum", [EvalMethod("zero", TensorDictModule(
        lambda o: torch.zeros(*o.shape[:-1], 1), in_keys=["observation"], out_keys=["action"]))],
        [sweep], max_steps=5, episodes=4, protocol="released_code")
    assert {r["protocol"] for r in rows} == {"released_code"}
    env = sweep.make_env(1.0)[0]
    td = env.reset()
    assert td["observation"].abs().max() <= 0.05


# ------------------------------------------------------------------ config and the released presets
@pytest.mark.parametrize("override, message", [
    ('+eval.start={theta: {uniform: [-4.0, 0.0]}, theta_dot: {uniform: [0.0, 0.1]}}', "eval.start.theta: uniform"),
    ('+eval.start={theta: {uniform: [0.0]}, theta_dot: {uniform: [0.0, 0.1]}}', "eval.start.theta.uniform=[0.0]"),
    ('+eval.start={angle: {uniform: [0.0, 0.1]}}', "eval.start.angle: unknown coordinate"),
    ('+eval.start={theta: {uniform: [0.0, 0.1]}}', "eval.start: no distribution for coordinate(s) ['theta_dot']"),
    ("+eval.nominal={lx: 0.5}", "eval.nominal={'lx': 0.5}"),
    ("+eval.nominal={l: -0.5}", "parameter 'l' must be > 0"),
])
def test_bad_start_or_nominal_fails_before_any_work(tmp_path, override, message):
    cfg = _compose(["experiment=smoke", "eval.protocol=released_code", override,
                    f"artefact_dir={tmp_path / 'artefacts'}"])
    with pytest.raises(ValueError) as err:
        run_pipeline(cfg, run_dir=tmp_path / "run")
    assert message in str(err.value)
    assert not (tmp_path / "run").exists() and not (tmp_path / "artefacts").exists()


def test_a_start_under_the_paper_text_protocol_is_refused(tmp_path):
    cfg = _compose(["experiment=smoke", '+eval.start={theta: {uniform: [0.0, 0.1]}, theta_dot: {uniform: [0.0, 0.1]}}'])
    with pytest.raises(ValueError, match="eval.protocol='paper_text'"):
        validate(cfg)


def _released(experiment: str):
    cfg = _compose([f"experiment={experiment}", f"eval={experiment}_released"])
    validate(cfg)
    sim = eval_protocol(cfg).simulator(build_simulator(cfg.env))
    sweeps = {k: evaluation_sims(sim, Perturbation(k, p.knob, list(p["values"]), p.mode, dict(p.fixed)))
              for k, p in perturbation_configs(cfg).items()}
    return cfg, sim, sweeps


def test_pendulum_released_preset_is_the_released_grid_from_upright():
    cfg, sim, sweeps = _released("pendulum")
    assert cfg.eval.protocol == "released_code" and cfg.eval.episodes == 20
    s0 = sim.sample_initial_state(100, generator=torch.Generator().manual_seed(0))
    assert s0.abs().max() <= 0.05
    lengths = [s.params["l"] for _, s, _ in sweeps["length_released"]]
    gravities = [s.params["g"] for _, s, _ in sweeps["gravity_released"]]
    assert len(lengths) == 48 and lengths[0] == pytest.approx(0.2) and lengths[-1] == pytest.approx(4.9)
    assert len(gravities) == 40 and gravities[0] == pytest.approx(0.0) and gravities[-1] == pytest.approx(39.0)
    # the training simulator is untouched
    assert build_simulator(cfg.env).start is None


def test_cartpole_released_preset_evaluates_at_l_05_and_g_98():
    cfg, sim, sweeps = _released("cartpole")
    assert sim.params["pole_length"] == 0.5 and sim.params["g"] == 9.8
    assert build_simulator(cfg.env).params["pole_length"] == 0.6  # training's nominal stays
    nominal_points = {k: [s for v, s, _ in pts if v == 0.0][0] for k, pts in sweeps.items()}
    for s in nominal_points.values():
        assert s.params["pole_length"] == 0.5 and s.params["g"] == 9.8 and s.params["force_mag"] == 10.0
    forces = [s.params["force_mag"] for _, s, _ in sweeps["force_mag_released"]]
    assert forces[0] == pytest.approx(2.0) and forces[-1] == pytest.approx(49.0)
    lengths = [s.params["pole_length"] for _, s, _ in sweeps["pole_length_released"]]
    assert lengths[0] == pytest.approx(0.1) and lengths[-1] == pytest.approx(2.45)
    s0 = sim.sample_initial_state(2000, generator=torch.Generator().manual_seed(0))
    assert s0[:, 2].abs().max() <= 0.2 and s0[:, 3].abs().max() <= 0.05 and s0[:, 0].std() < 0.03


def test_reacher_released_sweeps_leave_the_other_joint_at_zero():
    cfg, sim, sweeps = _released("reacher")
    assert sim.start is None  # Reacher's own reset
    assert set(sweeps) == {f"joint{j}_stiffness_springref{s}" for j in (0, 1) for s in (100, 50)}
    for name, pts in sweeps.items():
        joint, springref = int(name[5]), float(name.rsplit("springref", 1)[1])
        other = f"stiffness{1 - joint}"
        assert len(pts) == (40 if joint == 0 else 20)
        for value, s, _ in pts:
            assert s.params[f"stiffness{joint}"] == value and s.params[other] == 0.0
            assert s.params["springref0"] == s.params["springref1"] == springref
    assert [v for v, *_ in sweeps["joint0_stiffness_springref100"]][-1] == 97.5
    assert [v for v, *_ in sweeps["joint1_stiffness_springref50"]][-1] == 95.0


def test_default_protocol_fields_stay_out_of_the_evaluation_key():
    cfg = _compose(["experiment=smoke"])
    from omegaconf import OmegaConf

    plain = OmegaConf.to_container(cfg.eval)
    assert not {"protocol", "start", "nominal"} & set(eval_key(plain))
    released = OmegaConf.to_container(_compose(["experiment=pendulum", "eval=pendulum_released"]).eval)
    assert {"protocol", "start"} <= set(eval_key(released))
