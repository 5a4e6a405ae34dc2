"""The ``results.csv`` format: one row per evaluation episode, written and read back typed.

The rows come from :func:`~torchrl_dr.eval.harness.evaluate` and
:func:`~torchrl_dr.eval.harness.evaluate_env_sweeps`; :mod:`torchrl_dr.eval.report` and
:mod:`torchrl_dr.eval.stats` read them.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["RESULT_COLUMNS", "PAPER_TEXT", "write_results", "read_results"]

#: columns of ``results.csv`` (one row per episode).
RESULT_COLUMNS: tuple[str, ...] = (
    "method", "env", "perturbation", "value", "episode", "return", "seed", "queries",
    "queries_per_step", "diverged", "protocol",
)

#: the evaluation protocol of the paper's text: the system's own start distribution at the training
#: nominal (the ``protocol`` of rows that do not name one).
PAPER_TEXT = "paper_text"


def write_results(rows: Iterable[Mapping[str, Any]], path: Path | str) -> Path:
    """Writes rows to ``results.csv`` (columns :data:`RESULT_COLUMNS`, floats with repr precision).

    A row without ``protocol`` is written as :data:`PAPER_TEXT` (as :func:`read_results` reads it).
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(RESULT_COLUMNS))
        writer.writeheader()
        for row in rows:
            row = row if "protocol" in row else {**row, "protocol": PAPER_TEXT}
            missing = set(RESULT_COLUMNS) - set(row)
            if missing:
                raise ValueError(f"result row lacks columns {sorted(missing)}")
            writer.writerow({k: (repr(float(row[k])) if isinstance(row[k], float) else row[k]) for k in RESULT_COLUMNS})
    tmp.replace(path)
    return path


def read_results(path: Path | str) -> list[dict[str, Any]]:
    """Reads ``results.csv`` back into typed rows.

    Files written before a column existed read with its default: ``queries_per_step`` 0,
    ``diverged`` 0, ``protocol`` :data:`PAPER_TEXT`.

    Raises:
        ValueError: if a required column is missing.
    """
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        required = set(RESULT_COLUMNS) - {"queries_per_step", "diverged", "protocol"}
        missing = required - set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"{path}: missing columns {sorted(missing)}; expected {list(RESULT_COLUMNS)}")
        rows = []
        for r in reader:
            rows.append({
                "method": r["method"], "env": r["env"], "perturbation": r["perturbation"],
                "value": float(r["value"]), "episode": int(r["episode"]), "return": float(r["return"]),
                "seed": int(r["seed"]), "queries": int(r["queries"]),
                "queries_per_step": float(r.get("queries_per_step") or 0.0),
                "diverged": int(r.get("diverged") or 0),
                "protocol": r.get("protocol") or PAPER_TEXT,
            })
    return rows
