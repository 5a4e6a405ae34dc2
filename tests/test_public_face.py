"""The package's public face: the top-level names, each from one home, loaded lazily; examples use only them."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import torchrl_dr

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(torchrl_dr.PUBLIC_NAMES))
def test_public_name_comes_from_its_home(name):
    home = importlib.import_module(torchrl_dr.PUBLIC_NAMES[name])
    obj = getattr(torchrl_dr, name)
    assert obj is getattr(home, name)
    assert getattr(obj, "__module__", home.__name__) == home.__name__, f"{name} is defined in {obj.__module__}"
    assert name in torchrl_dr.__all__ and name in dir(torchrl_dr)


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        torchrl_dr.nope  # noqa: B018


def test_import_is_light_and_registers_nothing():
    code = ("import sys, torchrl_dr\n"
            "heavy = [m for m in ('torch', 'gymnasium', 'torchrl', 'hydra') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_no_name_is_exported_by_two_packages():
    homes: dict[str, list[str]] = {}
    for pkg in ("envs", "models", "collectors", "objectives", "planners", "theory", "eval", "modules", "data",
                "trainers"):
        mod = importlib.import_module(f"torchrl_dr.{pkg}")
        for name in getattr(mod, "__all__", ()):
            homes.setdefault(name, []).append(mod.__name__)
    assert {n: h for n, h in homes.items() if len(h) > 1} == {}
    from torchrl_dr import envs, models, planners

    for internal in ("planner_key", "stack_signature", "fit_planners_stacked", "VALUES"):
        assert internal not in planners.__all__
    assert "wrap_angle" not in envs.__all__ and "wrap_angle" not in models.__all__


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "examples").glob("*.py")))
def test_examples_import_only_public_names(script):
    tree = ast.parse((ROOT / "examples" / script).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("torchrl_dr"):
            assert not node.module.startswith("torchrl_dr.pipeline"), f"{script} imports {node.module}"
            mod = importlib.import_module(node.module)
            public = getattr(mod, "__all__", None)
            for alias in node.names:
                assert public is None or alias.name in public, f"{script}: {alias.name} is not public in {node.module}"
