"""docs/CONFIG.md is the current reference of every config key (generated from the schema's docstrings)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import config_reference  # noqa: E402


def test_config_reference_is_current():
    assert config_reference.main(["--check"]) == 0, "run: python scripts/config_reference.py"


def test_every_key_of_the_schema_is_documented():
    from torchrl_dr.config import Config

    text = config_reference.render()
    keys = [k for _, _, rows in config_reference.sections(Config) for k, *_ in rows]
    assert len(keys) > 100 and all(f"| `{k}` |" in text for k in keys)
    assert "| `eval.start` |" in text and "| `algo.mvr_rfvi.actor_critic.updates` |" in text


def test_an_undocumented_field_is_an_error():
    @dataclasses.dataclass
    class Bad:
        """A schema.

        Attributes:
            documented: yes.
        """

        documented: int = 1
        undocumented: int = 2

    with pytest.raises(SystemExit, match="Bad.undocumented"):
        config_reference.sections(Bad)


def test_readme_is_short_and_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 150
    block = text.split("```bash", 1)[1].split("```", 1)[0].split("\n")
    commands = [line.split("#")[0].strip() for line in block if line.strip()]
    assert commands == ["bash scripts/run_default.sh", "bash scripts/test.sh"]
    for path in ("results/REPORT.md", "docs/CONFIG.md", "docs/USAGE.md", "docs/CONTRACTS.md"):
        assert path in text and (ROOT / path).exists(), path
