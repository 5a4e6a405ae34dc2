"""Configs ship inside the package: a wheel holds them, and a non-editable install composes them.

The full check (a non-editable install running ``experiment=smoke`` end to end, ~2-3 min) is
``scripts/check_wheel_install.sh``; here the wheel is built and installed without dependencies
into a fresh venv that reuses this environment's packages, and ``python -m torchrl_dr.run --cfg
job`` (hydra composes and prints the config, then exits) runs from a directory outside the repo.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"  # the hydra groups; the wheel ships them as torchrl_dr.conf


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    # build from a copy of the sources: setuptools writes build/ and *.egg-info next to them
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for package in ("torchrl_dr", "hydra_plugins", "conf"):
        shutil.copytree(ROOT / package, src / package, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                           "-w", str(out), str(src)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot build a wheel offline here: {proc.stderr[-500:]}")
    return next(out.glob("torchrl_dr-*.whl"))


def test_every_conf_file_is_in_the_wheel(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"torchrl_dr/conf/{p.relative_to(CONF).as_posix()}" for p in CONF.rglob("*.yaml")}
    assert len(expected) > 20
    assert expected <= names, sorted(expected - names)
    assert "torchrl_dr/conf/__init__.py" in names
    # the package-dir mapping: nothing of the source tree's top-level conf/ lands under its own name
    assert not [n for n in names if n.startswith("conf/")]
    # the stacked sweeper's plugin module, in hydra's plugin namespace package
    assert "hydra_plugins/torchrl_dr_sweeper/__init__.py" in names
    # the GP hyperparameter tables, package data
    assert "torchrl_dr/gp_hyperparams.json" in names
    # the fused GP-mean kernel's C source (compiled on first use)
    assert "torchrl_dr/models/gp_mean_native.c" in names


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed (no deps; this environment's packages on a .pth)."""
    root = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root / "v")], check=True)
    py = root / "v" / "bin" / "python"
    vsite = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                           capture_output=True, text=True, check=True).stdout.strip()
    Path(vsite, "_reuse_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", vsite, str(wheel)],
                   check=True, capture_output=True)
    return py


def _run(py: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {"PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1", "HOME": str(cwd)}
    return subprocess.run([str(py), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_installed_package_runs_the_hydra_entry_point(installed, tmp_path):
    where = _run(installed, tmp_path, "-c", "import torchrl_dr; print(torchrl_dr.__file__)")
    assert where.returncode == 0, where.stderr
    assert str(ROOT) not in where.stdout and "site-packages" in where.stdout
    proc = _run(installed, tmp_path, "-m", "torchrl_dr.run", "--cfg", "job", "experiment=smoke")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "name: smoke" in proc.stdout
    tables = _run(installed, tmp_path, "-c", "from torchrl_dr.gp_hyperparams import HYPERPARAMS; "
                  "print(sorted(HYPERPARAMS), HYPERPARAMS['pendulum']['lengthscales'][0])")
    assert tables.returncode == 0, tables.stderr[-2000:]
    assert "['cartpole', 'pendulum', 'reacher'] [2.27, 7.73, 138.94]" in tables.stdout


def test_installed_package_ships_the_stacked_sweeper_plugin(installed, tmp_path):
    script = ("from hydra.core.plugins import Plugins\nfrom hydra.plugins.sweeper import Sweeper\n"
              "print([f'{c.__module__}.{c.__name__}' for c in Plugins.instance().discover(Sweeper)])\n")
    proc = _run(installed, tmp_path, "-c", script)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "hydra_plugins.torchrl_dr_sweeper.StackedSweeper" in proc.stdout
    proc = _run(installed, tmp_path, "-m", "torchrl_dr.run", "--cfg", "hydra", "experiment=smoke")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "_target_: hydra_plugins.torchrl_dr_sweeper.StackedSweeper" in proc.stdout


def test_another_project_uses_pkg_searchpath(installed, tmp_path):
    """A user's own primary config pulls torchrl_dr's groups through ``pkg://torchrl_dr.conf``."""
    conf = tmp_path / "my_conf"
    conf.mkdir()
    (conf / "my_config.yaml").write_text(
        "defaults:\n  - base_config\n  - env: cartpole\n  - model: gp\n  - collector: mvr\n"
        "  - behavior: mpc\n  - algo: cartpole\n  - eval: cartpole\n  - _self_\n"
        "hydra:\n  searchpath:\n    - pkg://torchrl_dr.conf\nname: mine\n")
    script = (
        "from hydra import compose, initialize_config_dir\n"
        "from torchrl_dr.config import validate\n"
        f"with initialize_config_dir(config_dir={str(conf)!r}, version_base='1.3'):\n"
        "    cfg = compose(config_name='my_config', overrides=['collector.budget=7'])\n"
        "validate(cfg)\n"
        "print(cfg.name, cfg.env.name, cfg.behavior.kind, cfg.collector.budget, sorted(cfg.eval.perturbations))\n"
    )
    proc = _run(installed, tmp_path, "-c", script)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["mine", "cartpole", "mpc", "7", "['force_mag',", "'gravity']"]
