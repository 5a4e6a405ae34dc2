"""experiments/launch.py: every preset's dry-run command composes a valid hydra config, without running work."""

from __future__ import annotations

import itertools
import shlex
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_dr.config import register_configs, validate

ROOT = Path(__file__).resolve().parent.parent
CONF = str(ROOT / "conf")
sys.path.insert(0, str(ROOT / "experiments"))
import launch  # noqa: E402

register_configs()


def _split_sweep(value: str) -> list[str]:
    """hydra's basic sweep syntax ``a,b,c`` (commas outside brackets / braces)."""
    out, depth, cur = [], 0, ""
    for ch in value:
        depth += ch in "[{(" 
        depth -= ch in "]})"
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    return out + [cur]


def _jobs(line: str) -> list[list[str]]:
    """The override lists of the runs one printed command line starts (a multirun: one per point)."""
    args = shlex.split(line)
    i = args.index("torchrl_dr.run")
    overrides = args[i + 1:]
    multirun = overrides[:1] == ["-m"]
    overrides = overrides[1:] if multirun else overrides
    if not multirun:
        return [overrides]
    choices = []
    for o in overrides:
        key, _, value = o.partition("=")
        choices.append([f"{key}={v}" for v in _split_sweep(value)])
    return [list(c) for c in itertools.product(*choices)]


def _dry_run(capsys, name: str, *args: str) -> list[str]:
    launch.main([name, "--dry-run", *args])
    return [line for line in capsys.readouterr().out.splitlines() if line.strip()]


@pytest.mark.parametrize("name", sorted(launch.PRESETS))
def test_every_preset_dry_run_composes_and_validates(name, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no outputs/ here: a dry run neither checks inputs nor runs anything
    preset = launch.PRESETS[name]
    lines = _dry_run(capsys, name)
    if preset.stacked:
        _check_stacked(preset, lines)
        return
    assert len(lines) == len(preset.seeds)
    assert not (tmp_path / "outputs").exists()
    n_jobs, first = 0, None
    for seed, line in zip(preset.seeds, lines):
        jobs = _jobs(line)
        assert len(jobs) >= (2 if preset.multirun else 1)
        for overrides in jobs:
            assert not any("{seed}" in o for o in overrides)
            if preset.needs:
                assert f"artefact_dir=outputs/{preset.needs}/seed_{seed}/artefacts" in overrides
        if first is None:  # the first seed's jobs are composed and validated in full
            for overrides in jobs:
                with initialize_config_dir(config_dir=CONF, version_base="1.3"):
                    cfg = compose(config_name="config", overrides=overrides)
                validate(cfg)
                assert cfg.name == preset.name and cfg.seed == seed
                if preset.needs:
                    assert cfg.artefact_dir == f"outputs/{preset.needs}/seed_{seed}/artefacts"
            first = (seed, jobs)
        else:  # the other seeds' jobs are the first seed's with only the seed (and its own settings) substituted
            s0, jobs0 = first
            own, own0 = dict(preset.seed_overrides).get(seed, ()), dict(preset.seed_overrides).get(s0, ())
            back = [[f"seed={s0}" if o == f"seed={seed}" else o.replace(f"seed_{seed}/", f"seed_{s0}/")
                     for o in job[:len(job) - len(own)]] + list(own0) for job in jobs]
            assert back == jobs0 and all(f"seed={seed}" in job for job in jobs)
            assert all(tuple(job[len(job) - len(own):]) == own for job in jobs)
        n_jobs += len(jobs)
    assert n_jobs >= len(preset.seeds)


def _trained_stage_kinds(cfg) -> set[str]:
    """The ``stack_stages`` kinds a run of ``cfg`` trains: ``offline`` (and its behaviour ``sac``) for
    an offline method, ``planner`` for an actor-critic planner, ``sac`` for the online SAC baseline."""
    from torchrl_dr.config import METHOD_LABELS, PLANNER_LABELS

    wanted = {m.split(" [")[0] for m in cfg.eval.methods} or {*METHOD_LABELS.values(), *PLANNER_LABELS.values(), "SAC"}
    kinds = set()
    if any(label in wanted for label in METHOD_LABELS.values()):
        kinds |= {"offline"} | ({"sac"} if cfg.behavior.kind == "sac" else set())
    if any(label in wanted and cfg.algo[k].route == "actor_critic" for k, label in PLANNER_LABELS.items()):
        kinds.add("planner")
    if "SAC" in wanted and cfg.behavior.kind == "sac":
        kinds.add("sac")
    return kinds


def _check_stacked(preset, lines):
    """One ``-m seed=... stack=[seed]`` command; its jobs differ in the seed only; each run's
    artefact_dir and output directory are its seed's."""
    assert len(lines) == 1
    jobs = _jobs(lines[0])
    assert len(jobs) == len(preset.seeds) and all("stack=[seed]" in job for job in jobs)
    assert "hydra.sweep.subdir=seed_${seed}" in jobs[0] and f"hydra.sweep.dir=outputs/{preset.name}" in jobs[0]
    for seed, job in zip(preset.seeds, jobs):
        assert f"seed={seed}" in job
        assert [o for o in job if not o.startswith("seed=")] == [o for o in jobs[0] if not o.startswith("seed=")]
    overrides = [o for o in jobs[0] if not o.startswith("hydra.")]
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    validate(cfg)
    assert cfg.name == preset.name and cfg.seed == preset.seeds[0] and list(cfg.stack) == ["seed"]
    # the kinds of stage its rows were trained with stacked stay stacked (so its keys stay the same)
    assert _trained_stage_kinds(cfg) <= set(cfg.stack_stages), (preset.name, list(cfg.stack_stages))
    if preset.needs:
        assert cfg.artefact_dir == f"outputs/{preset.needs}/seed_{preset.seeds[0]}/artefacts"


def test_dry_run_substitutes_seed_threads_and_extra_overrides(capsys):
    lines = _dry_run(capsys, "pendulum_fqi2000", "--seeds", "4", "7", "--threads", "3", "--",
                     "artefact_dir=elsewhere/seed_{seed}", "eval.episodes=2")
    assert len(lines) == 2
    for seed, line in zip((4, 7), lines):
        args = shlex.split(line)
        assert f"seed={seed}" in args and "num_threads=3" in args
        # the extra override comes last, so it wins over the preset's artefact_dir
        assert args[-2:] == [f"artefact_dir=elsewhere/seed_{seed}", "eval.episodes=2"]


def test_presets_replace_the_former_scripts_overrides():
    # spot checks of the overrides the deleted results/run_*.sh scripts passed
    assert launch.PRESETS["pendulum_paper"].threads == 2 and launch.PRESETS["pendulum_paper"].overrides == ()
    div = launch.PRESETS["pendulum_div"]
    assert div.multirun and "algo.mvr_rfqi.divergence=tv,kl,chi2" in div.overrides and div.seeds == (0, 1)
    assert "algo.rfqi.rho=0.1,0.3,0.5" in launch.PRESETS["pendulum_rho_rfqi"].overrides
    assert "algo.mvr_rfqi.rho=0.1,0.9" in launch.PRESETS["pendulum_rho_mvr_rfqi"].overrides
    assert "eval.methods=[MVR+FQI]" in launch.PRESETS["cartpole_paper_part_MVR_FQI"].overrides


@pytest.mark.parametrize("name", sorted(n for n, p in launch.PRESETS.items() if p.needs))
def test_preset_with_missing_input_fails_clearly(name, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    needs = launch.PRESETS[name].needs
    with pytest.raises(SystemExit) as err:
        launch.main([name, "--seeds", "0"])
    msg = str(err.value)
    assert f"outputs/{needs}/seed_0/artefacts does not exist" in msg
    assert f"launch.py {needs} --seeds 0" in msg
    assert capsys.readouterr().out == ""  # nothing was started
    (tmp_path / "outputs" / needs / "seed_0" / "artefacts").mkdir(parents=True)
    assert launch.missing_input(launch.PRESETS[name], 0) is None
    assert launch.missing_input(launch.PRESETS[name], 1) is not None


def test_unknown_preset_and_bad_threads_are_refused():
    with pytest.raises(SystemExit):
        launch.main(["no_such_preset", "--dry-run"])
    with pytest.raises(SystemExit, match="--threads must be >= 1"):
        launch.main(["planners_pendulum", "--threads", "0", "--dry-run"])


def test_per_seed_settings_come_last_and_unlisted_seeds_are_refused(capsys):
    preset = launch.PRESETS["chain_mvr_rfqi_value_clip_cartpole"]
    per_seed = dict(preset.seed_overrides)
    lines = _dry_run(capsys, preset.name)
    assert len(lines) == 3
    for seed, line in zip(preset.seeds, lines):
        args = shlex.split(line)
        assert args[-1] == per_seed[seed][-1] and f"seed={seed}" in args
    # the rule's radii, per seed (chain_mvr_rfqi_price_cartpole chose 0.3 / 0.2 / 0.3)
    assert [per_seed[s] for s in (0, 1, 2)] == [("algo.mvr_rfqi.rho=0.3",), ("algo.mvr_rfqi.rho=0.2",),
                                                ("algo.mvr_rfqi.rho=0.3",)]
    # an extra override still wins: it comes after the per-seed settings
    args = shlex.split(_dry_run(capsys, preset.name, "--seeds", "1", "--", "algo.mvr_rfqi.rho=0.1")[0])
    assert args[-2:] == ["algo.mvr_rfqi.rho=0.2", "algo.mvr_rfqi.rho=0.1"]
    launch.main(["--list"])  # the listing shows each seed's own settings
    listing = capsys.readouterr().out
    assert all(f"    seed {s}: {' '.join(o)}" in listing for s, o in preset.seed_overrides)
    with pytest.raises(SystemExit, match="seed 5 has none"):
        launch.main([preset.name, "--seeds", "0", "5", "--dry-run"])
    assert capsys.readouterr().out == ""  # refused before any command is printed


def test_per_seed_settings_are_checked_when_the_preset_is_defined():
    with pytest.raises(ValueError, match="cannot be stacked"):
        launch.Preset("cartpole", "x", seed_overrides=((0, ("a=1",)),), stacked=True)
    with pytest.raises(ValueError, match="lists a seed twice"):
        launch.Preset("cartpole", "x", seed_overrides=((0, ("a=1",)), (0, ("a=2",))))


def test_a_killed_launcher_stops_the_run_it_started(tmp_path):
    """SIGTERM to the launcher reaches its run: no run is left going on without its launcher."""
    import os
    import signal
    import subprocess
    import time

    pid_file = tmp_path / "child.pid"
    child = f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(120)"
    launcher = subprocess.Popen([sys.executable, "-c", (
        f"import sys; sys.path.insert(0, {str(ROOT / 'experiments')!r}); import launch; "
        f"launch.run_child([sys.executable, '-c', {child!r}])")])
    deadline = time.monotonic() + 60
    while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)
    child_pid = int(pid_file.read_text())
    launcher.send_signal(signal.SIGTERM)
    assert launcher.wait(timeout=60) != 0  # the run's kill is the launcher's failure
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(child_pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(child_pid, signal.SIGKILL)
        raise AssertionError("the run went on after its launcher was killed")


def test_run_child_raises_on_a_failing_run():
    import subprocess

    with pytest.raises(subprocess.CalledProcessError):
        launch.run_child([sys.executable, "-c", "raise SystemExit(3)"])
    launch.run_child([sys.executable, "-c", "pass"])


def test_status_prints_each_stage_of_each_seed_without_running_anything(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    launch.main(["reacher_paper", "--status", "--seeds", "0", "2"])
    out = capsys.readouterr().out
    assert not (tmp_path / "outputs").exists()
    assert "reacher_paper seed 0 (store outputs/planners_reacher/seed_0/artefacts):" in out
    assert "reacher_paper seed 2 (store outputs/planners_reacher/seed_2/artefacts):" in out
    sac = [line for line in out.splitlines() if line.startswith("behavior_model ")]
    assert len(sac) == 2 and all("not started" in line and "- / 1,000,000 steps" in line for line in sac)
    assert out.count("evaluation: not done") == 2
    launch.main(["reacher_paper", "--status", "--protocol", "released", "--seeds", "0"])
    assert "outputs/reacher_paper_released/seed_0/results.csv" in capsys.readouterr().out


def test_status_refuses_stacked_and_multirun_presets():
    stacked = next(n for n, p in sorted(launch.PRESETS.items()) if p.stacked)
    with pytest.raises(SystemExit, match=f"preset '{stacked}' is stacked"):
        launch.main([stacked, "--status"])
    multirun = next(n for n, p in sorted(launch.PRESETS.items()) if p.multirun and not p.stacked)
    with pytest.raises(SystemExit, match=f"preset '{multirun}' is a multirun"):
        launch.main([multirun, "--status"])
